// `scanclean watch SESSION`: follows a session on a server through the Watch stream, keeping a
// replica of its points, and prints one line per event (docs/cli.md).
#ifndef SCANCLEAN_CLIENT_CLI_WATCH_COMMAND_H_
#define SCANCLEAN_CLIENT_CLI_WATCH_COMMAND_H_

#include <cstdint>
#include <optional>
#include <string>

#include "absl/status/status.h"
#include "client/cli/output.h"
#include "client/cli/remote_backend.h"

namespace scanclean::cli {

struct WatchArgs {
  std::string session;                         // id or name
  std::uint64_t from_version = 0;              // 0: start with a snapshot
  std::optional<std::uint64_t> until_version;  // stop once the replica holds at least this
  std::string out;                             // write the replica here at the end
  bool ascii = false;                          // ascii PLY/PCD for `out`
};

// Runs until --until-version is reached, the stream ends or SIGINT/SIGTERM arrives; the
// latter two end cleanly (status OK) and still write `out`. Call before anything else in the
// process starts gRPC threads: it blocks those signals for the threads it creates.
absl::Status RunWatch(const std::string& target, const RemoteOptions& remote, const WatchArgs& args,
                      const Printer& printer);

}  // namespace scanclean::cli

#endif  // SCANCLEAN_CLIENT_CLI_WATCH_COMMAND_H_
