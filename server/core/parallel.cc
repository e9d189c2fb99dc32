#include "server/core/parallel.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <atomic>
#include <thread>

namespace scanclean {

int ResolveThreads(int threads) {
  if (threads > 0) return threads;
  const unsigned hw = std::thread::hardware_concurrency();
  return hw == 0 ? 1 : static_cast<int>(hw);
}

bool ParallelFor(std::size_t n, std::size_t grain, int threads, const Interrupter* interrupter,
                 const std::function<void(std::size_t begin, std::size_t end)>& fn) {
  std::atomic<bool> cancelled{false};
  auto run = [&](const tbb::blocked_range<std::size_t>& range) {
    if (cancelled.load(std::memory_order_relaxed) || WasCancelled(interrupter)) {
      cancelled.store(true, std::memory_order_relaxed);
      return;
    }
    fn(range.begin(), range.end());
  };
  grain = std::max<std::size_t>(grain, 1);
  const int workers = ResolveThreads(threads);
  if (workers == 1) {
    for (std::size_t b = 0; b < n; b += grain) run({b, std::min(n, b + grain)});
  } else {
    tbb::task_arena arena(workers);
    arena.execute([&] { tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n, grain), run); });
  }
  return !cancelled.load() && !WasCancelled(interrupter);
}

}  // namespace scanclean
