#include "server/service/tool_run.h"

#include <spdlog/spdlog.h>

#include <string>

#include "absl/strings/str_cat.h"
#include "server/session/outlier_cache.h"

namespace scanclean::service {

absl::StatusOr<ApplyResult> RunToolRequest(Session* session, const ToolRequest& request,
                                           std::string_view client, const Interrupter* interrupter,
                                           Deadline deadline, bool* cached_scores) {
  if (cached_scores != nullptr) *cached_scores = false;
  const std::string what = absl::StrCat("tool '", request.tool, "'");
  if (absl::Status s = CheckBeforeStart(what, deadline, interrupter); !s.ok()) return s;
  bool cached = false;
  absl::StatusOr<ApplyResult> result = session->ApplyTool(
      request.tool, client, [&](const SessionView& view) -> absl::StatusOr<Edit> {
        return RunToolWithOutlierCache(request, view, session->outlier_cache(), client, interrupter,
                                       &cached);
      });
  if (!result.ok()) return ExplainCancellation(result.status(), what, deadline);
  if (cached_scores != nullptr) *cached_scores = cached;
  return result;
}

void RecordToolOutcome(ServiceCore* core, const Session& session, std::string_view tool,
                       std::string_view client, std::uint64_t request_id,
                       const absl::StatusOr<ApplyResult>& result, bool cached) {
  if (!result.ok()) {
    spdlog::info("session {} tool {} client {}: request {}: {}", session.id(), tool, client,
                 request_id, std::string(result.status().message()));
    return;
  }
  core->counters().edits.fetch_add(1);
  if (tool == "outliers") {
    ServiceCounters& c = core->counters();
    (cached ? c.outlier_scores_reused : c.outlier_classifications).fetch_add(1);
  }
  spdlog::info("session {} tool {} client {}: request {}: version {} -{} ~{} +{} in {:.1f} ms",
               session.id(), tool, client, request_id, result->version, result->removed,
               result->changed, result->added, result->milliseconds);
}

}  // namespace scanclean::service
