#include "server/core/simd.h"

#include <cstdlib>
#include <string_view>

namespace scanclean {

SimdLevel DetectedSimdLevel() {
#if defined(__x86_64__)
  if (!__builtin_cpu_supports("avx2") || !__builtin_cpu_supports("fma")) {
    return SimdLevel::kBaseline;
  }
  if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq")) {
    return SimdLevel::kAvx512;
  }
  return SimdLevel::kAvx2;
#else
  return SimdLevel::kBaseline;
#endif
}

namespace {

SimdLevel ChooseLevel() {
  SimdLevel level = DetectedSimdLevel();
  const char* cap = std::getenv("SCANCLEAN_SIMD");
  if (cap == nullptr) return level;
  for (SimdLevel l : {SimdLevel::kBaseline, SimdLevel::kAvx2, SimdLevel::kAvx512}) {
    if (std::string_view(cap) == SimdLevelName(l) && l < level) level = l;
  }
  return level;
}

}  // namespace

SimdLevel ActiveSimdLevel() {
  static const SimdLevel level = ChooseLevel();
  return level;
}

const char* SimdLevelName(SimdLevel level) {
  switch (level) {
    case SimdLevel::kAvx2:
      return "avx2";
    case SimdLevel::kAvx512:
      return "avx512";
    case SimdLevel::kBaseline:
      break;
  }
  return "baseline";
}

}  // namespace scanclean
