// The `scanclean` command line (docs/cli.md): argument parsing and one handler per command.
#ifndef SCANCLEAN_CLIENT_CLI_COMMANDS_H_
#define SCANCLEAN_CLIENT_CLI_COMMANDS_H_

namespace scanclean::cli {

// Parses the arguments, runs the command and returns the process exit code.
int RunScanclean(int argc, char** argv);

}  // namespace scanclean::cli

#endif  // SCANCLEAN_CLIENT_CLI_COMMANDS_H_
