// Worker threads for the service: a plain FIFO pool and per-key strands on top of it.
#ifndef SCANCLEAN_SERVER_SERVICE_WORKER_POOL_H_
#define SCANCLEAN_SERVER_SERVICE_WORKER_POOL_H_

#include <condition_variable>
#include <cstddef>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

namespace scanclean::service {

// A fixed set of threads running posted tasks in FIFO order. Stop() runs what is queued and
// joins; tasks posted after Stop() run on the caller's thread (so that an RPC waiting on a
// task always completes).
class WorkerPool {
 public:
  WorkerPool(std::string name, int threads);
  ~WorkerPool();
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  void Post(std::function<void()> task);
  void Stop();
  int threads() const { return static_cast<int>(threads_.size()); }

 private:
  void Run();

  std::string name_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> queue_;
  bool stopping_ = false;
  std::vector<std::thread> threads_;
};

// Tasks posted to one strand run one at a time, in posting order, on the pool's threads;
// different strands run in parallel.
class Strand : public std::enable_shared_from_this<Strand> {
 public:
  explicit Strand(WorkerPool* pool) : pool_(pool) {}
  void Post(std::function<void()> task);
  // Tasks waiting (not counting the one running).
  std::size_t queued() const;

 private:
  void Drain();

  WorkerPool* pool_;
  mutable std::mutex mu_;
  std::deque<std::function<void()>> queue_;
  bool scheduled_ = false;
};

// One strand per key (a session id).
class StrandMap {
 public:
  explicit StrandMap(WorkerPool* pool) : pool_(pool) {}
  std::shared_ptr<Strand> Get(std::string_view key);
  void Forget(std::string_view key);

 private:
  WorkerPool* pool_;
  std::mutex mu_;
  std::map<std::string, std::shared_ptr<Strand>, std::less<>> strands_;
};

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_WORKER_POOL_H_
