#include "server/core/memory.h"

#include <algorithm>
#include <climits>

#if defined(__GLIBC__)
#include <malloc.h>
#endif

namespace scanclean {

bool KeepFreedMemory(std::size_t bytes) {
  if (bytes == 0) return false;
#if defined(__GLIBC__)
  const int value = static_cast<int>(std::min<std::size_t>(bytes, INT_MAX));
  return mallopt(M_MMAP_THRESHOLD, value) == 1 && mallopt(M_TRIM_THRESHOLD, value) == 1;
#else
  return false;
#endif
}

}  // namespace scanclean
