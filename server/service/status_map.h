// The one mapping from absl::Status (every layer below the service) to grpc::Status.
#ifndef SCANCLEAN_SERVER_SERVICE_STATUS_MAP_H_
#define SCANCLEAN_SERVER_SERVICE_STATUS_MAP_H_

#include <grpcpp/support/status.h>

#include <cstddef>
#include <string>
#include <string_view>

#include "absl/status/status.h"

namespace scanclean::service {

// Longest status message sent to a client, in bytes.
inline constexpr std::size_t kMaxStatusMessageBytes = 1024;

// Same code (the numeric values of absl::StatusCode and grpc::StatusCode agree; anything
// outside the known range becomes UNKNOWN), message cut to `max_bytes` on a UTF-8 boundary
// with "..." appended when cut.
grpc::Status ToGrpcStatus(const absl::Status& status,
                          std::size_t max_bytes = kMaxStatusMessageBytes);

// INVALID_ARGUMENT "field: what": how the service names the request field that is wrong.
absl::Status FieldError(std::string_view field, std::string_view what);

// The capped message alone (for per-request errors inside a response).
std::string CapMessage(std::string_view message, std::size_t max_bytes = kMaxStatusMessageBytes);

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_STATUS_MAP_H_
