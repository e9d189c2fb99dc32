// StoreMaintenance: the store's background work, off every edit's path.
#ifndef SCANCLEAN_SERVER_SESSION_STORE_MAINTENANCE_H_
#define SCANCLEAN_SERVER_SESSION_STORE_MAINTENANCE_H_

#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <thread>

namespace scanclean {

// One thread running posted jobs (journal snapshots, checkpoints) in order. The destructor
// runs what is queued, then joins. Thread-safe.
class StoreMaintenance {
 public:
  StoreMaintenance();
  ~StoreMaintenance();
  StoreMaintenance(const StoreMaintenance&) = delete;
  StoreMaintenance& operator=(const StoreMaintenance&) = delete;

  void Post(std::function<void()> job);
  // Waits until every job posted so far has run.
  void Drain();

 private:
  void Run();

  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> queue_;
  bool running_job_ = false;
  bool stopping_ = false;
  std::thread thread_;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_SESSION_STORE_MAINTENANCE_H_
