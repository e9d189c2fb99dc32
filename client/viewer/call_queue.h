// Calls to the server that the window must not wait for (selection changes, undo, redo), run
// one after the other on a worker thread in the order they were submitted.
#ifndef SCANCLEAN_CLIENT_VIEWER_CALL_QUEUE_H_
#define SCANCLEAN_CLIENT_VIEWER_CALL_QUEUE_H_

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"

namespace scanclean::viewer {

// What a finished call reports: its status, a line for the status bar, and the session version
// after it (0: the call made none).
struct CallResult {
  absl::Status status;
  std::string message;
  std::uint64_t version = 0;
};

class CallQueue {
 public:
  CallQueue();
  // Runs what was submitted, then joins the worker.
  ~CallQueue();
  CallQueue(const CallQueue&) = delete;
  CallQueue& operator=(const CallQueue&) = delete;

  void Submit(std::function<CallResult()> call);
  // The results of the calls finished since the last Take, in submission order.
  std::vector<CallResult> Take();
  // Until every submitted call has finished (false on timeout).
  bool WaitIdle(std::chrono::milliseconds timeout);
  // Calls submitted and not finished yet.
  std::size_t pending() const;

 private:
  void Run();

  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::deque<std::function<CallResult()>> queue_;
  std::vector<CallResult> done_;
  std::size_t running_ = 0;
  bool stop_ = false;
  std::thread worker_;
};

}  // namespace scanclean::viewer

#endif  // SCANCLEAN_CLIENT_VIEWER_CALL_QUEUE_H_
