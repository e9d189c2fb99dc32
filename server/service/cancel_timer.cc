#include "server/service/cancel_timer.h"

namespace scanclean::service {

CancelTimer::CancelTimer() : thread_([this] { Run(); }) {}

CancelTimer::~CancelTimer() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stopping_ = true;
  }
  cv_.notify_all();
  thread_.join();
}

std::uint64_t CancelTimer::Add(Clock::time_point at, Interrupter* interrupter) {
  std::lock_guard<std::mutex> lock(mu_);
  const std::uint64_t id = next_id_++;
  const bool earliest = pending_.empty() || at < pending_.begin()->first.first;
  pending_.emplace(std::make_pair(at, id), interrupter);
  if (earliest) cv_.notify_all();
  return id;
}

void CancelTimer::Remove(Clock::time_point at, std::uint64_t id) {
  std::lock_guard<std::mutex> lock(mu_);
  pending_.erase({at, id});
}

void CancelTimer::Run() {
  std::unique_lock<std::mutex> lock(mu_);
  while (!stopping_) {
    if (pending_.empty()) {
      cv_.wait(lock);
      continue;
    }
    const Clock::time_point next = pending_.begin()->first.first;
    if (Clock::now() < next) {
      cv_.wait_until(lock, next);
      continue;
    }
    // Cancel under the lock: a Guard being destroyed waits, so the interrupter is alive.
    pending_.begin()->second->Cancel();
    pending_.erase(pending_.begin());
  }
}

CancelTimer::Guard::Guard(CancelTimer* timer, Clock::time_point at, Interrupter* interrupter)
    : at_(at) {
  if (timer == nullptr || interrupter == nullptr || at == Clock::time_point::max()) return;
  timer_ = timer;
  id_ = timer->Add(at, interrupter);
}

CancelTimer::Guard::~Guard() {
  if (timer_ != nullptr) timer_->Remove(at_, id_);
}

bool CancelTimer::Guard::fired() const { return timer_ != nullptr && Clock::now() >= at_; }

}  // namespace scanclean::service
