// Running one tool request (or undo/redo) on a session, and recording its outcome.
#ifndef SCANCLEAN_SERVER_SERVICE_TOOL_RUN_H_
#define SCANCLEAN_SERVER_SERVICE_TOOL_RUN_H_

#include <cstdint>
#include <functional>
#include <string_view>

#include "absl/status/statusor.h"
#include "scanclean/v1/scanclean.pb.h"
#include "server/core/interrupter.h"
#include "server/service/deadline.h"
#include "server/service/service_core.h"
#include "server/session/session.h"
#include "server/tools/registry.h"

namespace scanclean::service {

// Runs one tool request on the calling thread (a strand), honouring the interrupter and the
// deadline, with the session's score cache offered to the tool (RunToolWithCache); `*info` (if
// given) tells whether the run scored points and reused cached scores.
absl::StatusOr<ApplyResult> RunToolRequest(Session* session, const ToolRequest& request,
                                           std::string_view client, const Interrupter* interrupter,
                                           Deadline deadline, ToolRunInfo* info = nullptr);

// RunToolRequest under the server's time limit (ServiceOptions::max_tool_seconds, see
// ToolTimeLimit): a run it stops fails with DEADLINE_EXCEEDED and changes nothing.
absl::StatusOr<ApplyResult> RunLimitedToolRequest(ServiceCore* core, Session* session,
                                                  const ToolRequest& request,
                                                  std::string_view client, Interrupter* interrupter,
                                                  Deadline deadline, ToolRunInfo* info = nullptr);

// Counts and logs the outcome of a tool request, undo or redo (`tool`) from `client`. `info`:
// whether the run scored points (a classification) and reused cached scores.
void RecordToolOutcome(ServiceCore* core, const Session& session, std::string_view tool,
                       std::string_view client, std::uint64_t request_id,
                       const absl::StatusOr<ApplyResult>& result, const ToolRunInfo& info = {});

// Runs `run` (which fills `*response` when it commits) once per (session, client, request_id)
// within the core's RequestWindow: a request whose id is recorded gets the recorded answer
// (`replayed` set) and `run` is not called; an id recorded for a different request
// (`fingerprint`) is INVALID_ARGUMENT. Call on the session's strand, so that requests of a
// session are looked up, run and recorded one at a time.
absl::Status RunOncePerRequestId(ServiceCore* core, const Session& session, std::string_view client,
                                 std::uint64_t request_id, std::uint64_t fingerprint,
                                 v1::ToolResponse* response,
                                 const std::function<absl::Status(v1::ToolResponse*)>& run);

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_TOOL_RUN_H_
