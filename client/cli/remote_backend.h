// The remote backend: the same commands over the scanclean.v1 wire API (`--server HOST:PORT`).
// Results are filled so that the printed JSON has the same keys and meaning as in embedded
// mode; "ms" is the wall time seen by the command line. Errors are the call's gRPC status
// (code and message) as an absl::Status.
#ifndef SCANCLEAN_CLIENT_CLI_REMOTE_BACKEND_H_
#define SCANCLEAN_CLIENT_CLI_REMOTE_BACKEND_H_

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "client/cli/backend.h"
#include "server/tools/registry.h"

namespace grpc {
class Channel;
}  // namespace grpc

namespace scanclean::client {
struct ConnectOptions;
}  // namespace scanclean::client

namespace scanclean::cli {

// How to reach the server: TLS and a bearer token (docs/security.md). Empty fields are taken
// from SCANCLEAN_TOKEN, SCANCLEAN_TLS_CA, SCANCLEAN_TLS_CERT, SCANCLEAN_TLS_KEY and
// SCANCLEAN_TLS_SERVER_NAME.
struct RemoteOptions {
  std::string token;            // --token
  std::string tls_ca;           // --tls-ca: PEM roots of the server's certificate; set: TLS
  std::string tls_cert;         // --tls-cert: PEM client certificate (mutual TLS)
  std::string tls_key;          // --tls-key
  std::string tls_server_name;  // --tls-server-name: name expected in the server's certificate
};

class RemoteBackend : public Backend {
 public:
  // The server's tool list (ListTools), in the server's order.
  virtual absl::StatusOr<std::vector<ToolInfo>> Tools() = 0;
  // "host:port" this backend talks to.
  virtual const std::string& target() const = 0;
};

// The client library's options for `options`, empty fields from the environment.
client::ConnectOptions ToConnectOptions(const RemoteOptions& options);

// Connects at once, waiting up to 3 s for a server that is still starting (`server & scanclean
// ...` in a script); a server that is not there shows up as UNAVAILABLE on the first call.
// Fails at once for unreadable TLS files or a token that would travel without TLS to a
// non-loopback server.
absl::StatusOr<std::unique_ptr<RemoteBackend>> OpenRemoteBackend(const std::string& target,
                                                                 const RemoteOptions& options);

// The wait OpenRemoteBackend does, for the commands that open their own channel (watch).
void WaitForStartingServer(grpc::Channel& channel);

}  // namespace scanclean::cli

#endif  // SCANCLEAN_CLIENT_CLI_REMOTE_BACKEND_H_
