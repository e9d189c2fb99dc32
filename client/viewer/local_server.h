// A private scanclean-server on loopback, for `scanclean-viewer FILE` without a server.
#ifndef SCANCLEAN_CLIENT_VIEWER_LOCAL_SERVER_H_
#define SCANCLEAN_CLIENT_VIEWER_LOCAL_SERVER_H_

#include <sys/types.h>

#include <memory>
#include <string>

#include "absl/status/statusor.h"

namespace scanclean::viewer {

// A scanclean-server child process listening on 127.0.0.1 (a free port) with a temporary data
// directory. The destructor stops it (SIGTERM, then waits) and removes the directory.
class LocalServer {
 public:
  // Starts `server_binary` and waits (up to 30 s) until it reports its port.
  static absl::StatusOr<std::unique_ptr<LocalServer>> Start(const std::string& server_binary);
  ~LocalServer();
  LocalServer(const LocalServer&) = delete;
  LocalServer& operator=(const LocalServer&) = delete;

  // "127.0.0.1:PORT".
  const std::string& target() const { return target_; }

 private:
  LocalServer() = default;

  pid_t pid_ = -1;
  std::string dir_;
  std::string target_;
};

// The scanclean-server to start: `flag` when set, else the one beside this executable, else
// "scanclean-server" from PATH.
std::string FindServerBinary(const std::string& flag);

}  // namespace scanclean::viewer

#endif  // SCANCLEAN_CLIENT_VIEWER_LOCAL_SERVER_H_
