#include "server/service/latency_window.h"

#include <algorithm>
#include <cmath>

namespace scanclean::service {

LatencyWindow::LatencyWindow(std::size_t capacity) : capacity_(std::max<std::size_t>(1, capacity)) {
  ring_.reserve(capacity_);
}

void LatencyWindow::Add(double seconds) {
  if (!std::isfinite(seconds) || seconds < 0.0) seconds = 0.0;
  std::lock_guard<std::mutex> lock(mu_);
  if (ring_.size() < capacity_) {
    ring_.push_back(seconds);
  } else {
    ring_[next_] = seconds;
  }
  next_ = (next_ + 1) % capacity_;
  ++count_;
  sum_ += seconds;
}

LatencyWindow::Summary LatencyWindow::Summarize() const {
  std::vector<double> v;
  Summary s;
  {
    std::lock_guard<std::mutex> lock(mu_);
    v = ring_;
    s.count = count_;
    s.sum = sum_;
  }
  s.window = v.size();
  if (v.empty()) return s;
  std::sort(v.begin(), v.end());
  // Nearest rank: the smallest sample with at least q of the window at or below it.
  const auto rank = [&](double q) {
    const auto r = static_cast<std::size_t>(std::ceil(q * static_cast<double>(v.size())));
    return v[std::clamp<std::size_t>(r, 1, v.size()) - 1];
  };
  s.p50 = rank(0.5);
  s.p99 = rank(0.99);
  s.max = v.back();
  return s;
}

}  // namespace scanclean::service
