#include "server/service/deadline.h"

#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"

namespace scanclean::service {

bool PastDeadline(Deadline deadline) { return std::chrono::system_clock::now() > deadline; }

absl::Status CheckBeforeStart(std::string_view what, Deadline deadline,
                              const Interrupter* interrupter) {
  if (PastDeadline(deadline)) {
    return absl::DeadlineExceededError(
        absl::StrCat(AbslView(what), ": the deadline passed before it started"));
  }
  if (WasCancelled(interrupter)) {
    return absl::CancelledError(absl::StrCat(AbslView(what), ": cancelled"));
  }
  return absl::OkStatus();
}

absl::Status ExplainCancellation(absl::Status status, std::string_view what, Deadline deadline) {
  if (status.code() == absl::StatusCode::kCancelled && PastDeadline(deadline)) {
    return absl::DeadlineExceededError(
        absl::StrCat(AbslView(what), ": the deadline passed while it ran"));
  }
  return status;
}

CancelTimer::Clock::time_point ToolTimeLimit::EndOf(double seconds) {
  if (!(seconds > 0.0) || seconds > 1e9) return CancelTimer::Clock::time_point::max();
  return CancelTimer::Clock::now() + std::chrono::duration_cast<CancelTimer::Clock::duration>(
                                         std::chrono::duration<double>(seconds));
}

ToolTimeLimit::ToolTimeLimit(CancelTimer* timer, double seconds, Interrupter* interrupter)
    : seconds_(seconds), guard_(timer, EndOf(seconds), interrupter) {}

absl::Status ToolTimeLimit::Explain(absl::Status status, std::string_view what) const {
  if (status.code() == absl::StatusCode::kCancelled && guard_.fired()) {
    return absl::DeadlineExceededError(
        absl::StrCat(AbslView(what), ": stopped after the server's limit of ", seconds_,
                     " s per tool run (--max-tool-seconds); nothing was changed"));
  }
  return status;
}

}  // namespace scanclean::service
