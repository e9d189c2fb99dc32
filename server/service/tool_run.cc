#include "server/service/tool_run.h"

#include <spdlog/spdlog.h>

#include <optional>
#include <string>

#include "absl/strings/str_cat.h"
#include "server/core/log_text.h"
#include "server/session/outlier_cache.h"

namespace scanclean::service {

absl::StatusOr<ApplyResult> RunToolRequest(Session* session, const ToolRequest& request,
                                           std::string_view client, const Interrupter* interrupter,
                                           Deadline deadline, ToolRunInfo* info) {
  if (info != nullptr) *info = ToolRunInfo{};
  const std::string what = absl::StrCat("tool '", request.tool, "'");
  if (absl::Status s = CheckBeforeStart(what, deadline, interrupter); !s.ok()) return s;
  ToolRunInfo run_info;
  absl::StatusOr<ApplyResult> result = session->ApplyTool(
      request.tool, client, [&](const SessionView& view) -> absl::StatusOr<Edit> {
        return RunToolWithCache(request, view, session->outlier_cache(), client, interrupter,
                                &run_info);
      });
  if (!result.ok()) return ExplainCancellation(result.status(), what, deadline);
  if (info != nullptr) *info = run_info;
  return result;
}

absl::StatusOr<ApplyResult> RunLimitedToolRequest(ServiceCore* core, Session* session,
                                                  const ToolRequest& request,
                                                  std::string_view client, Interrupter* interrupter,
                                                  Deadline deadline, ToolRunInfo* info) {
  const ToolTimeLimit limit(&core->cancel_timer(), core->options().max_tool_seconds, interrupter);
  absl::StatusOr<ApplyResult> result =
      RunToolRequest(session, request, client, interrupter, deadline, info);
  if (result.ok()) return result;
  return limit.Explain(result.status(), absl::StrCat("tool '", request.tool, "'"));
}

void RecordToolOutcome(ServiceCore* core, const Session& session, std::string_view tool,
                       std::string_view client, std::uint64_t request_id,
                       const absl::StatusOr<ApplyResult>& result, const ToolRunInfo& info) {
  if (!result.ok()) {
    spdlog::info("session {} tool {} client {}: request {}: {}", session.id(), tool,
                 LogSafe(client), request_id, LogSafe(std::string(result.status().message())));
    return;
  }
  core->counters().edits.fetch_add(1);
  core->counters().edit_seconds.Add(result->milliseconds / 1000.0);
  if (info.scored) {
    ServiceCounters& c = core->counters();
    (info.scores_cached ? c.outlier_scores_reused : c.outlier_classifications).fetch_add(1);
  }
  spdlog::info("session {} tool {} client {}: request {}: version {} -{} ~{} +{} in {:.1f} ms",
               session.id(), tool, LogSafe(client), request_id, result->version, result->removed,
               result->changed, result->added, result->milliseconds);
}

absl::Status RunOncePerRequestId(ServiceCore* core, const Session& session, std::string_view client,
                                 std::uint64_t request_id, std::uint64_t fingerprint,
                                 v1::ToolResponse* response,
                                 const std::function<absl::Status(v1::ToolResponse*)>& run) {
  absl::StatusOr<std::optional<v1::ToolResponse>> recorded =
      core->requests().Find(session.id(), client, request_id, fingerprint);
  if (!recorded.ok()) {
    spdlog::info("session {} client {}: request {}: {}", session.id(), LogSafe(client), request_id,
                 LogSafe(std::string(recorded.status().message())));
    return recorded.status();
  }
  if (recorded->has_value()) {
    *response = **std::move(recorded);
    spdlog::info("session {} client {}: request {}: answered again (version {}), not applied",
                 session.id(), LogSafe(client), request_id, response->version());
    return absl::OkStatus();
  }
  absl::Status status = run(response);
  if (status.ok())
    core->requests().Record(session.id(), client, request_id, fingerprint, *response);
  return status;
}

}  // namespace scanclean::service
