// Channels to a scanclean-server: plaintext on loopback, TLS (optionally with a client
// certificate) elsewhere, and a bearer token on every call (docs/security.md).
#ifndef SCANCLEAN_CLIENT_LIB_CONNECT_H_
#define SCANCLEAN_CLIENT_LIB_CONNECT_H_

#include <grpcpp/grpcpp.h>

#include <memory>
#include <string>

#include "absl/status/statusor.h"

namespace scanclean::client {

struct ConnectOptions {
  std::string token;            // bearer token sent with every call; empty: none
  std::string tls_ca_file;      // PEM roots that signed the server's certificate; set: TLS
  std::string tls_cert_file;    // PEM client certificate for mutual TLS (with tls_key_file)
  std::string tls_key_file;     // PEM private key of tls_cert_file
  std::string tls_server_name;  // name to check in the server's certificate instead of the
                                // target's host (tests, servers reached by address)
};

// `options` with its empty fields taken from the environment: SCANCLEAN_TOKEN,
// SCANCLEAN_TLS_CA, SCANCLEAN_TLS_CERT, SCANCLEAN_TLS_KEY, SCANCLEAN_TLS_SERVER_NAME.
ConnectOptions FromEnvironment(ConnectOptions options);

// A channel to `target` ("host:port"). TLS when tls_ca_file is set, else plaintext. The token
// travels as "authorization: Bearer TOKEN": as gRPC call credentials over TLS, and over
// plaintext only to a loopback target (IsLoopbackAddress) — to any other target a token
// without TLS is InvalidArgument, since it would cross the network in the clear. NotFound /
// InvalidArgument name a PEM file that cannot be read.
absl::StatusOr<std::shared_ptr<grpc::Channel>> Connect(const std::string& target,
                                                       const ConnectOptions& options);

// A plaintext channel without a token (loopback servers without authentication).
std::shared_ptr<grpc::Channel> Connect(const std::string& target);

}  // namespace scanclean::client

#endif  // SCANCLEAN_CLIENT_LIB_CONNECT_H_
