// The session commands: import, export, sessions, delete, info, backup and watch (docs/cli.md).
#include <cstdint>
#include <memory>
#include <string>

#include "absl/strings/str_cat.h"
#include "client/cli/cli_context.h"
#include "client/cli/progress.h"
#include "client/cli/watch_command.h"

namespace scanclean::cli {
namespace {

struct SessionArgs {
  std::string session;  // id or name
  std::string file;
  std::string name;
  bool ascii = false;
};

CLI::Option* AddSessionArg(CLI::App* sub, SessionArgs& args) {
  return sub->add_option("session", args.session, "session id or name")->required();
}

void AddImport(CommandSet& commands) {
  auto args = std::make_shared<SessionArgs>();
  CLI::App* sub =
      commands.Add("import", "read a point file into a new session", [args](Context& ctx) {
        return WithBackend(ctx, [&](Backend& b) {
          Progress progress(ctx.ShowProgress());
          absl::StatusOr<ImportResult> r = b.Import(args->file, args->name, progress.interrupter());
          if (r.ok()) {
            for (const std::string& warning : r->warnings) ctx.printer().Warning(warning);
          }
          return Print(ctx, r);
        });
      });
  sub->add_option("file", args->file, "point file (.ply .pcd .las .xyz .csv .txt .pts .obj)")
      ->required();
  sub->add_option("--name", args->name, "session name (default: the file's stem)");
}

void AddExport(CommandSet& commands) {
  auto args = std::make_shared<SessionArgs>();
  CLI::App* sub = commands.Add("export", "write a session to a point file", [args](Context& ctx) {
    return WithBackend(ctx, [&](Backend& b) {
      Progress progress(ctx.ShowProgress());
      absl::StatusOr<ExportResult> r =
          b.Export(args->session, args->file, args->ascii, progress.interrupter());
      if (r.ok()) {
        for (const std::string& warning : WriteWarnings(r->file, r->report)) {
          ctx.printer().Warning(warning);
        }
      }
      return Print(ctx, r);
    });
  });
  AddSessionArg(sub, *args);
  sub->add_option("file", args->file, "output file; the extension picks the format")->required();
  sub->add_flag("--ascii", args->ascii, "ascii PLY/PCD instead of binary");
}

void AddListDeleteInfo(CommandSet& commands) {
  commands.Add("sessions", "list sessions", [](Context& ctx) {
    return WithBackend(ctx, [&](Backend& b) { return Print(ctx, b.ListSessions()); });
  });

  auto args = std::make_shared<SessionArgs>();
  CLI::App* delete_cmd =
      commands.Add("delete", "delete a session and its stored data", [args](Context& ctx) {
        return WithBackend(ctx, [&](Backend& b) -> absl::Status {
          if (absl::Status s = b.DeleteSession(args->session); !s.ok()) return s;
          ctx.printer().Result({{"deleted", args->session}},
                               absl::StrCat("deleted ", args->session));
          return absl::OkStatus();
        });
      });
  AddSessionArg(delete_cmd, *args);

  CLI::App* info_cmd = commands.Add(
      "info", "points, bounds, columns, history and selection of a session", [args](Context& ctx) {
        return WithBackend(ctx, [&](Backend& b) { return Print(ctx, b.Info(args->session)); });
      });
  AddSessionArg(info_cmd, *args);
}

void AddBackup(CommandSet& commands) {
  auto dir = std::make_shared<std::string>();
  CLI::App* sub = commands.Add(
      "backup",
      "copy the whole store into a new directory (a data directory of its own); a running "
      "server keeps serving meanwhile",
      [dir](Context& ctx) {
        return WithBackend(ctx, [&](Backend& b) { return Print(ctx, b.Backup(*dir)); });
      });
  sub->add_option("dir", *dir, "directory to create (absent or empty)")->required();
}

void AddWatch(CommandSet& commands) {
  struct WatchCommandArgs {
    WatchArgs watch;
    std::uint64_t until_version = 0;
    CLI::Option* until_opt = nullptr;
  };
  auto args = std::make_shared<WatchCommandArgs>();
  CLI::App* sub = commands.Add(
      "watch", "follow a session on a server, one line per change", [args](Context& ctx) {
        if (ctx.Server().empty()) {
          return absl::FailedPreconditionError(
              "watch needs a server: give --server HOST:PORT or set SCANCLEAN_SERVER");
        }
        if (args->until_opt->count() > 0) args->watch.until_version = args->until_version;
        return RunWatch(ctx.Server(), ctx.remote_options(), args->watch, ctx.printer());
      });
  sub->add_option("session", args->watch.session, "session id or name")->required();
  args->until_opt = sub->add_option("--until-version", args->until_version,
                                    "stop once the replica holds this version");
  sub->add_option("--from-version", args->watch.from_version,
                  "the version already held: deltas after it, no snapshot");
  sub->add_option("--out", args->watch.out, "write the replica to this point file at the end");
  sub->add_flag("--ascii", args->watch.ascii, "ascii PLY/PCD for --out");
}

}  // namespace

void AddSessionCommands(CommandSet& commands) {
  AddImport(commands);
  AddExport(commands);
  AddListDeleteInfo(commands);
  AddBackup(commands);
  AddWatch(commands);
}

}  // namespace scanclean::cli
