// Transport security of the server's listener: TLS from PEM files, optionally mutual.
#ifndef SCANCLEAN_SERVER_SERVICE_TLS_H_
#define SCANCLEAN_SERVER_SERVICE_TLS_H_

#include <grpcpp/security/server_credentials.h>

#include <memory>
#include <string>

#include "absl/status/statusor.h"

namespace scanclean::service {

struct ServerTlsFiles {
  std::string cert_file;       // PEM certificate chain of the server; empty: plaintext
  std::string key_file;        // PEM private key of that certificate
  std::string client_ca_file;  // PEM roots for client certificates; set: mutual TLS (required)
};

// Plaintext credentials when no file is given, else TLS (gRPC's SSL credentials) with the
// certificate and key, requiring and verifying a client certificate signed by the client CA
// when one is given. InvalidArgument for a certificate without a key (or the reverse) or a
// client CA without a certificate; NotFound / InvalidArgument naming the file that cannot be
// read or holds no PEM block. The key's contents never appear in a message.
absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> MakeServerCredentials(
    const ServerTlsFiles& files);

// The whole file, or NotFound naming it.
absl::StatusOr<std::string> ReadPemFile(const std::string& path, const char* what);

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_TLS_H_
