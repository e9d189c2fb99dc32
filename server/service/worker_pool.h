// Worker threads for the service: a growing FIFO pool and per-key strands and lanes on top.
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

// Threads running posted tasks in FIFO order. It starts with `threads` threads and adds one
// (up to `max_threads`) whenever a task is posted while every thread is busy, so that tasks
// that block or run long (a minute-long tool, a session load) never keep short ones waiting
// for a thread; CPU is shared by the kernel. Threads are kept once started. Stop() runs what
// is queued and joins; tasks posted after Stop() run on the caller's thread (so that an RPC
// waiting on a task always completes).
class WorkerPool {
 public:
  WorkerPool(std::string name, int threads, int max_threads = 0);  // max 0 = threads
  ~WorkerPool();
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  void Post(std::function<void()> task);
  void Stop();
  // Threads started so far.
  int threads() const;

 private:
  void Run();
  void StartThreadLocked();

  std::string name_;
  int max_threads_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> queue_;
  int idle_ = 0;  // threads waiting for a task
  bool stopping_ = false;
  std::vector<std::thread> threads_;
};

// Tasks posted to one strand start in posting order, at most `concurrency` at a time, on the
// pool's threads; with concurrency 1 (a strand proper) they run one at a time, in order.
// Different strands run in parallel. Waiting tasks hold no thread.
class Strand : public std::enable_shared_from_this<Strand> {
 public:
  explicit Strand(WorkerPool* pool, int concurrency = 1)
      : pool_(pool), concurrency_(concurrency < 1 ? 1 : concurrency) {}
  void Post(std::function<void()> task);
  // Tasks waiting (not counting the ones running).
  std::size_t queued() const;

 private:
  void Drain();

  WorkerPool* pool_;
  const int concurrency_;
  mutable std::mutex mu_;
  std::deque<std::function<void()>> queue_;
  int draining_ = 0;  // Drain tasks scheduled or running
};

// Per key (a session id): the writer strand (edits, selections, classifications: one at a
// time, in order) and the reader lane (downloads: at most `reader_concurrency` at a time),
// so that one session's work holds at most 1 + reader_concurrency threads of the pool.
class StrandMap {
 public:
  explicit StrandMap(WorkerPool* pool, int reader_concurrency = 2)
      : pool_(pool), reader_concurrency_(reader_concurrency) {}
  std::shared_ptr<Strand> Get(std::string_view key);
  std::shared_ptr<Strand> Readers(std::string_view key);
  void Forget(std::string_view key);

 private:
  struct Lanes {
    std::shared_ptr<Strand> writer;
    std::shared_ptr<Strand> readers;
  };
  Lanes& LanesLocked(std::string_view key);

  WorkerPool* pool_;
  const int reader_concurrency_;
  std::mutex mu_;
  std::map<std::string, Lanes, std::less<>> lanes_;
};

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_WORKER_POOL_H_
