// The latencies of the last events of one kind, for the quantiles the metrics endpoint serves.
#ifndef SCANCLEAN_SERVER_SERVICE_LATENCY_WINDOW_H_
#define SCANCLEAN_SERVER_SERVICE_LATENCY_WINDOW_H_

#include <cstddef>
#include <cstdint>
#include <mutex>
#include <vector>

namespace scanclean::service {

// A ring of the last `capacity` samples (seconds) and the count and sum of every sample ever
// added. Thread-safe; Add is a lock and a store.
class LatencyWindow {
 public:
  explicit LatencyWindow(std::size_t capacity = 4096);

  void Add(double seconds);

  struct Summary {
    std::uint64_t count = 0;  // every sample added
    double sum = 0.0;         // their sum, seconds
    std::size_t window = 0;   // samples the quantiles are taken over (the last ones)
    double p50 = 0.0;         // quantiles of the window (nearest rank); 0 when it is empty
    double p99 = 0.0;
    double max = 0.0;
  };
  Summary Summarize() const;

 private:
  mutable std::mutex mu_;
  std::vector<double> ring_;
  std::size_t capacity_;
  std::size_t next_ = 0;
  std::uint64_t count_ = 0;
  double sum_ = 0.0;
};

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_LATENCY_WINDOW_H_
