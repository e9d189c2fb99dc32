// The one place that decides what a deadline means for work on a worker thread.
#ifndef SCANCLEAN_SERVER_SERVICE_DEADLINE_H_
#define SCANCLEAN_SERVER_SERVICE_DEADLINE_H_

#include <chrono>
#include <string_view>

#include "absl/status/status.h"
#include "server/core/interrupter.h"
#include "server/service/cancel_timer.h"

namespace scanclean::service {

// The call's deadline (grpc::ServerContext::deadline(); time_point::max() when none).
using Deadline = std::chrono::system_clock::time_point;

bool PastDeadline(Deadline deadline);

// Before work named `what` (e.g. "tool 'erase'") starts: DEADLINE_EXCEEDED when the deadline
// has passed, CANCELLED when the call was cancelled, else OK.
absl::Status CheckBeforeStart(std::string_view what, Deadline deadline,
                              const Interrupter* interrupter);

// After the work: a CANCELLED result of work that ran past its deadline is reported as
// DEADLINE_EXCEEDED (gRPC cancels a call whose deadline passes); anything else unchanged.
absl::Status ExplainCancellation(absl::Status status, std::string_view what, Deadline deadline);

// The server's limit on one tool run (--max-tool-seconds): from construction, `interrupter`
// is cancelled once `seconds` have passed (0 or less: no limit), and Explain reports a run it
// stopped as DEADLINE_EXCEEDED naming the limit. Lives as long as the run.
class ToolTimeLimit {
 public:
  ToolTimeLimit(CancelTimer* timer, double seconds, Interrupter* interrupter);
  // `status` of the run named `what`: a CANCELLED the limit caused becomes DEADLINE_EXCEEDED.
  absl::Status Explain(absl::Status status, std::string_view what) const;

 private:
  static CancelTimer::Clock::time_point EndOf(double seconds);
  const double seconds_;
  CancelTimer::Guard guard_;
};

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_DEADLINE_H_
