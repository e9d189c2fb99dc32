// Thread-count resolution and a cancellable parallel loop shared by the core
// kernels.
#ifndef SCANCLEAN_SERVER_CORE_PARALLEL_H_
#define SCANCLEAN_SERVER_CORE_PARALLEL_H_

#include <cstddef>
#include <functional>

#include "server/core/interrupter.h"

namespace scanclean {

// Number of worker threads for a `threads` option (0 = all cores), at least 1.
int ResolveThreads(int threads);

// Calls `fn(begin, end)` for blocks of about `grain` indices covering [0, n),
// on `threads` workers (0 = all cores; 1 runs inline, in order). Blocks write
// disjoint outputs, so results do not depend on the thread count. Once
// `interrupter` is cancelled no further block starts; returns false in that
// case (the caller reports kCancelled and discards its outputs).
bool ParallelFor(std::size_t n, std::size_t grain, int threads, const Interrupter* interrupter,
                 const std::function<void(std::size_t begin, std::size_t end)>& fn);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_PARALLEL_H_
