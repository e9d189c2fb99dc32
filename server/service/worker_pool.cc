#include "server/service/worker_pool.h"

#include <utility>

namespace scanclean::service {

WorkerPool::WorkerPool(std::string name, int threads, int max_threads) : name_(std::move(name)) {
  if (threads < 1) threads = 1;
  max_threads_ = max_threads < threads ? threads : max_threads;
  std::lock_guard<std::mutex> lock(mu_);
  threads_.reserve(threads);
  for (int i = 0; i < threads; ++i) StartThreadLocked();
}

WorkerPool::~WorkerPool() { Stop(); }

void WorkerPool::StartThreadLocked() {
  threads_.emplace_back([this] { Run(); });
}

int WorkerPool::threads() const {
  std::lock_guard<std::mutex> lock(mu_);
  return static_cast<int>(threads_.size());
}

void WorkerPool::Post(std::function<void()> task) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (!stopping_) {
      queue_.push_back(std::move(task));
      // Idle threads not yet woken by earlier posts are taken by those tasks.
      if (static_cast<std::size_t>(idle_) < queue_.size() &&
          static_cast<int>(threads_.size()) < max_threads_) {
        StartThreadLocked();
      }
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
  // No thread is started once stopping_ is set, so the vector is stable.
  for (std::thread& t : threads_) t.join();
  threads_.clear();
}

void WorkerPool::Run() {
  for (;;) {
    std::function<void()> task;
    {
      std::unique_lock<std::mutex> lock(mu_);
      ++idle_;
      cv_.wait(lock, [this] { return stopping_ || !queue_.empty(); });
      --idle_;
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
    // A drainer busy with a long task takes nothing else: start another one while below the
    // concurrency (one that finds the queue empty just ends).
    if (draining_ < concurrency_) {
      ++draining_;
      schedule = true;
    }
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
        --draining_;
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
      --draining_;
      return;
    }
  }
  pool_->Post([self = shared_from_this()] { self->Drain(); });
}

StrandMap::Lanes& StrandMap::LanesLocked(std::string_view key) {
  auto it = lanes_.find(key);
  if (it == lanes_.end()) {
    Lanes lanes{std::make_shared<Strand>(pool_, 1),
                std::make_shared<Strand>(pool_, reader_concurrency_)};
    it = lanes_.emplace(std::string(key), std::move(lanes)).first;
  }
  return it->second;
}

std::shared_ptr<Strand> StrandMap::Get(std::string_view key) {
  std::lock_guard<std::mutex> lock(mu_);
  return LanesLocked(key).writer;
}

std::shared_ptr<Strand> StrandMap::Readers(std::string_view key) {
  std::lock_guard<std::mutex> lock(mu_);
  return LanesLocked(key).readers;
}

void StrandMap::Forget(std::string_view key) {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = lanes_.find(key);
  if (it != lanes_.end()) lanes_.erase(it);
}

}  // namespace scanclean::service
