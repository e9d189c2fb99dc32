#include "server/service/worker_pool.h"

#include <utility>

namespace scanclean::service {

WorkerPool::WorkerPool(std::string name, int threads) : name_(std::move(name)) {
  if (threads < 1) threads = 1;
  threads_.reserve(threads);
  for (int i = 0; i < threads; ++i) threads_.emplace_back([this] { Run(); });
}

WorkerPool::~WorkerPool() { Stop(); }

void WorkerPool::Post(std::function<void()> task) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (!stopping_) {
      queue_.push_back(std::move(task));
      cv_.notify_one();
      return;
    }
  }
  task();
}

void WorkerPool::Stop() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (stopping_) return;
    stopping_ = true;
  }
  cv_.notify_all();
  for (std::thread& t : threads_) t.join();
  threads_.clear();
}

void WorkerPool::Run() {
  for (;;) {
    std::function<void()> task;
    {
      std::unique_lock<std::mutex> lock(mu_);
      cv_.wait(lock, [this] { return stopping_ || !queue_.empty(); });
      if (queue_.empty()) return;  // stopping and drained
      task = std::move(queue_.front());
      queue_.pop_front();
    }
    task();
  }
}

void Strand::Post(std::function<void()> task) {
  bool schedule = false;
  {
    std::lock_guard<std::mutex> lock(mu_);
    queue_.push_back(std::move(task));
    if (!scheduled_) scheduled_ = schedule = true;
  }
  if (schedule) pool_->Post([self = shared_from_this()] { self->Drain(); });
}

std::size_t Strand::queued() const {
  std::lock_guard<std::mutex> lock(mu_);
  return queue_.size();
}

void Strand::Drain() {
  // Runs a bounded number of tasks, then yields the thread to other strands.
  for (int i = 0; i < 8; ++i) {
    std::function<void()> task;
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (queue_.empty()) {
        scheduled_ = false;
        return;
      }
      task = std::move(queue_.front());
      queue_.pop_front();
    }
    task();
  }
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (queue_.empty()) {
      scheduled_ = false;
      return;
    }
  }
  pool_->Post([self = shared_from_this()] { self->Drain(); });
}

std::shared_ptr<Strand> StrandMap::Get(std::string_view key) {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = strands_.find(key);
  if (it == strands_.end()) {
    it = strands_.emplace(std::string(key), std::make_shared<Strand>(pool_)).first;
  }
  return it->second;
}

void StrandMap::Forget(std::string_view key) {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = strands_.find(key);
  if (it != strands_.end()) strands_.erase(it);
}

}  // namespace scanclean::service
