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

}  // namespace scanclean::service
