// What every `scanclean` command shares: the global flags, the backend opened on first use,
// the printer, and the table of subcommands with their handlers. Each command group
// (session_commands.cc, edit_commands.cc, tool_commands.cc, file_commands.cc) adds its
// subcommands to a CommandSet; commands.cc parses and runs the one given.
#ifndef SCANCLEAN_CLIENT_CLI_CLI_CONTEXT_H_
#define SCANCLEAN_CLIENT_CLI_CLI_CONTEXT_H_

#include <CLI/CLI.hpp>
#include <functional>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "client/cli/backend.h"
#include "client/cli/output.h"
#include "client/cli/remote_backend.h"
#include "server/tools/registry.h"

namespace scanclean::cli {

struct GlobalFlags {
  std::string data_dir;
  std::string server;  // HOST:PORT: remote mode
  RemoteOptions remote;
  bool json = false;
  bool quiet = false;
  int verbose = 0;
};

// Opens the backend on first use, so that file-only commands need no data dir.
class Context {
 public:
  explicit Context(const GlobalFlags& flags) : flags_(flags), printer_(flags.json, flags.quiet) {}

  const Printer& printer() const { return printer_; }
  // The remote backend with a server (--server or $SCANCLEAN_SERVER), else the embedded one
  // over DataDir().
  absl::StatusOr<Backend*> backend();
  // The remote backend, or null in embedded mode.
  RemoteBackend* remote();
  // --server, else $SCANCLEAN_SERVER; empty: embedded mode.
  std::string Server() const;
  // --token and the TLS flags (empty fields come from the environment when connecting).
  const RemoteOptions& remote_options() const { return flags_.remote; }
  // --data-dir, else $SCANCLEAN_DATA_DIR, else ./scanclean-data.
  std::string DataDir() const;
  // A progress bar only for people watching a terminal.
  bool ShowProgress() const;

 private:
  const GlobalFlags& flags_;
  Printer printer_;
  std::unique_ptr<Backend> backend_;
  RemoteBackend* remote_ = nullptr;
};

using Handler = std::function<absl::Status(Context&)>;

// The subcommands of one `scanclean` invocation and what each runs once parsed.
class CommandSet {
 public:
  explicit CommandSet(CLI::App* app) : app_(app) {}

  // Adds subcommand `name`; its options are added to the returned App by the caller.
  CLI::App* Add(const std::string& name, const std::string& help, Handler handler);
  // The handler of the parsed subcommand, or null when none was given.
  const Handler* Parsed() const;

 private:
  CLI::App* app_;
  std::vector<std::pair<CLI::App*, Handler>> commands_;
};

// The command groups (docs/cli.md).
void AddSessionCommands(CommandSet& commands);  // import export sessions delete info watch
void AddEditCommands(CommandSet& commands);     // select undo redo
void AddToolCommands(CommandSet& commands);     // the registry tools, apply, classify, tools
void AddFileCommands(CommandSet& commands);     // clean render generate

// --- Helpers shared by the groups -----------------------------------------------------------

// Splits "key=value" words into parameters.
absl::StatusOr<ToolParams> ParseParams(const std::vector<std::string>& words);
// Adds the scope flags (--brush SPEC, --selection) to a tool's parameters.
absl::Status AddScope(const std::string& brush, bool selection, ToolParams* params);

// Runs `fn` against the backend.
template <typename Fn>
absl::Status WithBackend(Context& ctx, Fn&& fn) {
  absl::StatusOr<Backend*> backend = ctx.backend();
  if (!backend.ok()) return backend.status();
  return fn(**backend);
}

// Prints a backend result (JSON or the human line).
template <typename Result>
absl::Status Print(Context& ctx, const absl::StatusOr<Result>& r) {
  if (!r.ok()) return r.status();
  ctx.printer().Result(ToJson(*r), HumanLine(*r));
  return absl::OkStatus();
}

}  // namespace scanclean::cli

#endif  // SCANCLEAN_CLIENT_CLI_CLI_CONTEXT_H_
