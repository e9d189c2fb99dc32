#include "client/cli/commands.h"

#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <exception>
#include <iostream>
#include <string>
#include <string_view>

#include "absl/strings/str_cat.h"
#include "client/cli/cli_context.h"
#include "client/cli/output.h"
#include "server/core/memory.h"

namespace scanclean::cli {
namespace {

bool WantsJson(int argc, char** argv) {
  for (int i = 1; i < argc; ++i) {
    if (std::string_view(argv[i]) == "--json") return true;
  }
  return false;
}

void SetUpLogging(const GlobalFlags& flags) {
  // Logs go to stderr: stdout carries results only.
  auto logger = spdlog::stderr_color_mt("scanclean");
  spdlog::set_default_logger(logger);
  spdlog::level::level_enum level = spdlog::level::warn;
  if (flags.quiet) level = spdlog::level::err;
  if (flags.verbose == 1) level = spdlog::level::info;
  if (flags.verbose >= 2) level = spdlog::level::debug;
  spdlog::set_level(level);
}

void AddGlobalFlags(CLI::App& app, GlobalFlags& flags, bool* version) {
  app.add_flag("--version", *version, "print the version and exit");
  app.add_option("--data-dir", flags.data_dir,
                 "where sessions are kept (default: $SCANCLEAN_DATA_DIR, else ./scanclean-data)");
  app.add_option("--server", flags.server,
                 "HOST:PORT of a scanclean-server: remote mode (default: $SCANCLEAN_SERVER)");
  app.add_option("--token", flags.remote.token,
                 "bearer token for the server (default: $SCANCLEAN_TOKEN, which, unlike this "
                 "flag, other users cannot see in the process list)");
  app.add_option("--tls-ca", flags.remote.tls_ca,
                 "PEM roots of the server's certificate: connect with TLS (default: "
                 "$SCANCLEAN_TLS_CA)");
  app.add_option("--tls-cert", flags.remote.tls_cert,
                 "PEM client certificate for mutual TLS (default: $SCANCLEAN_TLS_CERT)");
  app.add_option("--tls-key", flags.remote.tls_key,
                 "PEM key of --tls-cert (default: $SCANCLEAN_TLS_KEY)");
  app.add_option("--tls-server-name", flags.remote.tls_server_name,
                 "name to expect in the server's certificate instead of the --server host "
                 "(default: $SCANCLEAN_TLS_SERVER_NAME)");
  app.add_flag("--json", flags.json, "print one JSON object per result on stdout");
  app.add_flag("-q,--quiet", flags.quiet, "print nothing but errors (and --json results)");
  app.add_flag("-v,--verbose", flags.verbose, "more log output on stderr (repeat for more)");
}

}  // namespace

int RunScanclean(int argc, char** argv) {
  // Embedded mode runs the tools in this process (see KeepFreedMemory).
  KeepFreedMemory();
  GlobalFlags flags;
  bool version = false;
  CLI::App app{"scanclean: clean 3D scans (point clouds) from the command line"};
  app.require_subcommand(0, 1);
  app.fallthrough();
  AddGlobalFlags(app, flags, &version);
  CommandSet commands(&app);
  AddSessionCommands(commands);
  AddEditCommands(commands);
  AddToolCommands(commands);
  AddFileCommands(commands);

  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    const Printer printer(WantsJson(argc, argv), false);
    return printer.Error(absl::InvalidArgumentError(e.what()));
  }

  SetUpLogging(flags);
  Context ctx(flags);
  const Handler* handler = commands.Parsed();
  if (handler == nullptr && version) {
    ctx.printer().Result({{"version", SCANCLEAN_VERSION}},
                         absl::StrCat("scanclean ", SCANCLEAN_VERSION));
    return 0;
  }
  if (handler == nullptr) {
    // No command: the help, on stderr (stdout carries results), as a usage error.
    std::cerr << app.help();
    return ctx.printer().Error(absl::InvalidArgumentError(
        "a command is required (scanclean COMMAND --help describes each)"));
  }
  absl::Status status;
  try {
    status = (*handler)(ctx);
  } catch (const std::exception& e) {
    status = absl::InternalError(e.what());
  }
  return status.ok() ? 0 : ctx.printer().Error(status);
}

}  // namespace scanclean::cli
