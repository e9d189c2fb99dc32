// Cancellation and progress for long-running work (cf. OpenVDB's util::NullInterrupter).
#ifndef SCANCLEAN_SERVER_CORE_INTERRUPTER_H_
#define SCANCLEAN_SERVER_CORE_INTERRUPTER_H_

#include <atomic>
#include <functional>
#include <string_view>
#include <utility>

namespace scanclean {

class MemoryBudget;  // server/core/memory_budget.h

// Passed by pointer into tools, readers and writers. Work polls `cancelled()` at coarse
// intervals and returns `absl::CancelledError` when it is set, leaving its inputs unchanged.
// `Report` forwards a completed fraction in [0, 1] to an optional sink (a progress bar, a
// Watch progress event). It also carries the memory budget that work reserves from before a
// large allocation (ReserveMemory in server/core/memory_budget.h), so that a tool reaches the
// server's budget through what it already receives. Thread-safe: cancel from any thread;
// reports may come from workers; set the budget before handing the interrupter to work.
class Interrupter {
 public:
  using ProgressSink = std::function<void(std::string_view stage, double fraction)>;

  Interrupter() = default;
  explicit Interrupter(ProgressSink sink) : sink_(std::move(sink)) {}
  Interrupter(const Interrupter&) = delete;
  Interrupter& operator=(const Interrupter&) = delete;

  void Cancel() { cancelled_.store(true, std::memory_order_relaxed); }
  bool cancelled() const { return cancelled_.load(std::memory_order_relaxed); }

  void Report(std::string_view stage, double fraction) const {
    if (sink_) sink_(stage, fraction);
  }

  // The budget of the call this interrupter belongs to; null: none (never refuses).
  void set_memory_budget(MemoryBudget* budget) { budget_ = budget; }
  MemoryBudget* memory_budget() const { return budget_; }

 private:
  std::atomic<bool> cancelled_{false};
  ProgressSink sink_;
  MemoryBudget* budget_ = nullptr;
};

// True when `interrupter` is set and cancelled; null means "never cancelled".
inline bool WasCancelled(const Interrupter* interrupter) {
  return interrupter != nullptr && interrupter->cancelled();
}

inline void ReportProgress(const Interrupter* interrupter, std::string_view stage,
                           double fraction) {
  if (interrupter != nullptr) interrupter->Report(stage, fraction);
}

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_INTERRUPTER_H_
