// scanclean: the command line (docs/cli.md).
#include "client/cli/commands.h"

int main(int argc, char** argv) { return scanclean::cli::RunScanclean(argc, argv); }
