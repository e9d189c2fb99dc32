#include "client/viewer/call_queue.h"

#include <utility>

namespace scanclean::viewer {

CallQueue::CallQueue() : worker_([this] { Run(); }) {}

CallQueue::~CallQueue() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stop_ = true;
  }
  cv_.notify_all();
  worker_.join();
}

void CallQueue::Submit(std::function<CallResult()> call) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    queue_.push_back(std::move(call));
  }
  cv_.notify_all();
}

std::vector<CallResult> CallQueue::Take() {
  std::lock_guard<std::mutex> lock(mu_);
  return std::exchange(done_, {});
}

bool CallQueue::WaitIdle(std::chrono::milliseconds timeout) {
  std::unique_lock<std::mutex> lock(mu_);
  return cv_.wait_for(lock, timeout, [this] { return queue_.empty() && running_ == 0; });
}

std::size_t CallQueue::pending() const {
  std::lock_guard<std::mutex> lock(mu_);
  return queue_.size() + running_;
}

void CallQueue::Run() {
  std::unique_lock<std::mutex> lock(mu_);
  for (;;) {
    cv_.wait(lock, [this] { return stop_ || !queue_.empty(); });
    if (queue_.empty()) return;  // stopping, and nothing left to run
    std::function<CallResult()> call = std::move(queue_.front());
    queue_.pop_front();
    ++running_;
    lock.unlock();
    CallResult result = call();
    lock.lock();
    --running_;
    done_.push_back(std::move(result));
    cv_.notify_all();
  }
}

}  // namespace scanclean::viewer
