// CancelTimer: cancels interrupters when their time limit passes (--max-tool-seconds).
#ifndef SCANCLEAN_SERVER_SERVICE_CANCEL_TIMER_H_
#define SCANCLEAN_SERVER_SERVICE_CANCEL_TIMER_H_

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <map>
#include <mutex>
#include <thread>
#include <utility>

#include "server/core/interrupter.h"

namespace scanclean::service {

// One thread that calls Interrupter::Cancel at a given time. Work registers its interrupter
// for as long as it runs (a Guard) and checks Guard::fired() when it comes back cancelled:
// the time limit stopped it, not the client. Thread-safe.
class CancelTimer {
 public:
  using Clock = std::chrono::steady_clock;

  CancelTimer();
  ~CancelTimer();
  CancelTimer(const CancelTimer&) = delete;
  CancelTimer& operator=(const CancelTimer&) = delete;

  // Cancels `interrupter` at `at` unless the guard is destroyed first. A null timer, or
  // `at` == Clock::time_point::max(), makes a guard that never fires.
  class Guard {
   public:
    Guard(CancelTimer* timer, Clock::time_point at, Interrupter* interrupter);
    ~Guard();
    Guard(const Guard&) = delete;
    Guard& operator=(const Guard&) = delete;
    // True once the timer has cancelled the interrupter.
    bool fired() const;

   private:
    CancelTimer* timer_ = nullptr;
    std::uint64_t id_ = 0;
    Clock::time_point at_;
  };

 private:
  std::uint64_t Add(Clock::time_point at, Interrupter* interrupter);
  void Remove(Clock::time_point at, std::uint64_t id);
  void Run();

  std::mutex mu_;
  std::condition_variable cv_;
  std::map<std::pair<Clock::time_point, std::uint64_t>, Interrupter*> pending_;
  std::uint64_t next_id_ = 1;
  bool stopping_ = false;
  std::thread thread_;
};

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_CANCEL_TIMER_H_
