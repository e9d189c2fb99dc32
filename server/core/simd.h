// The vector paths of the core's kernels: which one runs, decided once per process, and the
// attributes that compile a function for it.
//
// Every kernel with a vector path (the MLS passes and gathers, the robust row fit, the grid
// kNN scan) asks ActiveSimdLevel() which path to take and compiles its vector functions with
// SCANCLEAN_TARGET_AVX2 / SCANCLEAN_TARGET_AVX512, so that one build runs on any x86-64 and
// uses what the processor has. Whether a multiply and an add may fuse is a property of the
// file, set by its compile flags in server/core/CMakeLists.txt (-ffp-contract), never by
// function attributes. Each vector kernel keeps its scalar form as the test oracle.
#ifndef SCANCLEAN_SERVER_CORE_SIMD_H_
#define SCANCLEAN_SERVER_CORE_SIMD_H_

namespace scanclean {

// Ordered: a level includes the ones below it.
enum class SimdLevel : int {
  kBaseline = 0,  // x86-64's SSE2 (or another architecture): the four-lane and scalar paths
  kAvx2 = 1,      // AVX2 with FMA
  kAvx512 = 2,    // AVX-512 foundation and DQ, besides AVX2 and FMA
};

// What the processor offers.
SimdLevel DetectedSimdLevel();
// The level the kernels use: the processor's, capped by SCANCLEAN_SIMD in the environment
// (`baseline`, `avx2` or `avx512`; read once, at the first call; an unknown value is
// ignored), so that tests and benchmarks run every path a machine has.
SimdLevel ActiveSimdLevel();
// "baseline", "avx2", "avx512".
const char* SimdLevelName(SimdLevel level);

}  // namespace scanclean

#if defined(__x86_64__)
#define SCANCLEAN_TARGET_AVX2 gnu::target("avx2,fma")
#define SCANCLEAN_TARGET_AVX512 gnu::target("avx512f,avx512dq,avx2,fma")
#endif

#endif  // SCANCLEAN_SERVER_CORE_SIMD_H_
