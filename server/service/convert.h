// Conversions between the wire messages and the session layer's types (no geometry).
#ifndef SCANCLEAN_SERVER_SERVICE_CONVERT_H_
#define SCANCLEAN_SERVER_SERVICE_CONVERT_H_

#include <grpcpp/grpcpp.h>

#include <cstdint>
#include <string>
#include <string_view>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "scanclean/v1/scanclean.pb.h"
#include "server/core/sample_scan.h"
#include "server/session/session.h"
#include "server/tools/registry.h"

namespace scanclean::service {

// Fills `info` from a session (its summary and origin) or from a catalog summary.
void FillSessionInfo(const Session& session, v1::SessionInfo* info);
void FillSessionInfo(const SessionSummary& summary, v1::SessionInfo* info);

// The tool request of a wire ToolRequest: tool name and params through the registry, then the
// wire scope (when set) on top. INVALID_ARGUMENT names the field.
absl::StatusOr<ToolRequest> ToToolRequest(const v1::ToolRequest& request);

// The generator options of a CreateSession sample; INVALID_ARGUMENT names the field,
// RESOURCE_EXHAUSTED when `points` is above `max_points`.
absl::StatusOr<SampleScanOptions> ToSampleOptions(const v1::SampleScan& sample,
                                                  std::uint64_t max_points);

void FillToolResponse(const ApplyResult& result, std::uint64_t request_id,
                      v1::ToolResponse* response);
// The response of a failed request inside an Edit stream (code and capped message).
v1::ToolResponse ToolErrorResponse(std::uint64_t request_id, const absl::Status& status);

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_CONVERT_H_
