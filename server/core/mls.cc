#include "server/core/mls.h"

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <mutex>
#include <numeric>
#include <utility>

#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include "absl/container/flat_hash_map.h"
#include "absl/strings/str_format.h"
#include "server/core/memory.h"
#include "server/core/mix.h"
#include "server/core/parallel.h"
#include "server/core/plane_fit.h"
#include "server/core/radix_sort.h"

namespace scanclean {
namespace {

// A neighbourhood whose spread (largest covariance entry) is below this fraction of h^2 is
// treated as coincident samples.
constexpr double kCoincidentSpread = 1e-12;
// Middle eigenvalue at most this fraction of the largest: collinear samples, no plane (a strip
// a thousandth as wide as it is long). Not PlaneFit's kCollinearRatio (1e-10): the weighted
// moments here are summed in float lanes, whose rounding (relative ~1e-7) gives exactly
// collinear samples a middle eigenvalue of that order, so the cut must lie well above it.
constexpr double kFloatMomentsCollinearRatio = 1e-6;
// Samples are gathered once within this multiple of the cutoff radius and reused while the
// reference point x_r stays inside the gathered ball.
constexpr float kGatherSlack = 1.15f;
// Aitken steps of the reference-plane iteration: at most this many times the last step.
constexpr double kMaxAitkenFactor = 4.0;
// Surfaces of fewer samples are built on the calling thread (a pass over them takes less than
// starting the workers).
constexpr std::size_t kParallelBuild = std::size_t{1} << 16;
// Planes remembered for the cycle test of the reference-plane iteration.
constexpr int kCycleMemory = 4;
// Polynomial fit: smallest pivot of the (scaled) normal equations relative to the largest
// below which the fit counts as ill-conditioned.
constexpr double kPivotRatio = 1e-7;
// Polynomial fit: the origin of the (u, v) parameterisation lies more than this many weighted
// standard deviations from the weighted mean of the samples: the neighbourhood is one-sided
// and the quadratic would extrapolate.
constexpr double kOneSidedSigma = 2.5;

// The scale chosen from the data (MlsOptions::h_scale = 0; MlsScaleReport, ChooseScales).
// Surfaces of fewer samples take the paper's adaptive h with kFallbackHScale.
constexpr std::size_t kMinScaleSamples = 200;
constexpr double kFallbackHScale = 2.0;
// One probe per kScaleProbeShare samples, at least kMinScaleProbes (or every sample), at most
// kMaxScaleProbes.
constexpr std::size_t kScaleProbeShare = 8;
constexpr std::size_t kMinScaleProbes = 1500;
constexpr std::size_t kMaxScaleProbes = 60000;
// Region cells are sized to hold about this many probes on average (halving or doubling it
// moved the family's ratios by a few per cent either way, no trend).
constexpr double kScaleProbesPerRegion = 64.0;
// The candidate scales: h = kFirstScale * kScaleStep^j * (mean k-neighbour distance), j <
// kScaleLevels; the first kInitialScaleLevels for every probe, the next ones where a region's
// error still falls at the largest so far.
constexpr double kFirstScale = 0.8;
constexpr double kScaleStep = 1.4142135623730951;
constexpr int kScaleLevels = 8;
constexpr int kInitialScaleLevels = 3;
// Probe projections: converged at moves below kProbeTolerance h (the divergence is a
// difference of two of them); the divergence by a move of kDivergenceStep h along the normal
// (0.1 and 0.4 chose alike); a region's mean divergence counts at most kMaxDivergence.
constexpr double kProbeTolerance = 1e-5;
constexpr double kDivergenceStep = 0.2;
constexpr double kMaxDivergence = 0.99;

// The candidate block of one grid cell: the samples of the 3x3x3 cells around it, in cell key
// order (z, then y, then x) and storage order within a cell, i.e. the order of Gather.
struct Block {
  std::uint64_t surface_id = 0;  // 0: empty
  std::uint64_t key = 0;
  // Every sample within the box [lo, hi] is in the block (the centre cell grown by one cell).
  Eigen::Vector3f lo = Eigen::Vector3f::Zero();
  Eigen::Vector3f hi = Eigen::Vector3f::Zero();
  std::vector<std::uint32_t> index;
  std::vector<float> px, py, pz;
  std::vector<float> d2;  // per query: squared distances to x
  // Per row of cells (dz, dy in -1..1, row 3 (dz + 1) + dy + 1): the first occupied cell
  // (in key order) at or after the row's first block cell, where the next block's search
  // for the row starts when the next query is in a later cell of the same row.
  std::uint32_t row_cursor[9] = {};
};

// The squared length of (dx, dy, dz), in one fixed evaluation order for every gather path.
inline float Dist2(float dx, float dy, float dz) { return dx * dx + dy * dy + dz * dz; }

// Ids that tell the surfaces apart in the thread-local block cache.
std::atomic<std::uint64_t> next_surface_id{1};

// An allocator whose value-less construct leaves the element uninitialised, so that growing a
// scratch buffer before filling it does not first zero it.
template <typename T>
struct UninitializedAllocator : std::allocator<T> {
  template <typename U>
  struct rebind {
    using other = UninitializedAllocator<U>;
  };
  UninitializedAllocator() = default;
  template <typename U>
  UninitializedAllocator(const UninitializedAllocator<U>&) noexcept {}
  template <typename U>
  void construct(U* p) noexcept {
    ::new (static_cast<void*>(p)) U;
  }
  template <typename U, typename... Args>
  void construct(U* p, Args&&... args) {
    ::new (static_cast<void*>(p)) U(std::forward<Args>(args)...);
  }
};
template <typename T>
using Buffer = std::vector<T, UninitializedAllocator<T>>;

// Room past the gathered samples for the widest pass's lanes.
constexpr std::size_t kLanes = 16;
// The gathered samples are padded to a multiple of the active passes' lanes (PassLanes()).
std::size_t PassLanes();

// Per-thread scratch of Project, so that a projection allocates nothing once warm.
// The gathered support is kept as structure-of-arrays offsets from the gather centre, padded
// to a multiple of kLanes with far-off offsets (outside every cutoff ball the passes use), so
// that the fused weight and moment passes run over whole vectors.
struct Scratch {
  Buffer<std::uint32_t> index;  // sample indices of the current gather (unpadded)
  Buffer<float> gx, gy, gz;     // their offsets from the gather centre (padded)
  Buffer<float> w;              // the weights of the last pass (padded; pads 0)
  Buffer<float> knn;            // candidate squared distances of the adaptive h
  Block block;

  std::size_t size() const { return index.size(); }
  std::size_t padded() const { return gx.size(); }
  void Clear() {
    index.clear();
    gx.clear();
    gy.clear();
    gz.clear();
  }
  // Pads the offsets with `far` (componentwise) up to a multiple of PassLanes().
  void Pad(float far) {
    const std::size_t n = index.size();
    const std::size_t lanes = PassLanes();
    const std::size_t m = (n + lanes - 1) / lanes * lanes;
    gx.resize(n);
    gy.resize(n);
    gz.resize(n);
    gx.resize(m, far);
    gy.resize(m, far);
    gz.resize(m, far);
  }
};

// Vectors of four (SSE) and eight (AVX2) floats (GCC/Clang vector extension) and their lane
// masks. The fused passes below are written once over the vector type and take eight lanes
// where the processor has AVX2 and FMA (chosen once per process; see MulAdd) and four
// elsewhere, so a process's results never depend on the order or the thread count. The
// helpers are only ever inlined, so the eight-lane ones run with AVX2 enabled; GCC's note
// that a 32-byte vector changes the calling convention without AVX (-Wpsabi) does not apply
// and is silenced for the rest of the file (templates are instantiated at its end).
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wpsabi"
#endif
using F4 = float __attribute__((vector_size(16)));
using I4 = std::int32_t __attribute__((vector_size(16)));
using F8 = float __attribute__((vector_size(32)));
using I8 = std::int32_t __attribute__((vector_size(32)));
using F16 = float __attribute__((vector_size(64)));
using I16 = std::int32_t __attribute__((vector_size(64)));
template <typename V>
struct MaskOf;
template <>
struct MaskOf<F4> {
  using type = I4;
};
template <>
struct MaskOf<F8> {
  using type = I8;
};
template <>
struct MaskOf<F16> {
  using type = I16;
};
template <typename V>
constexpr std::size_t kLanesOf = sizeof(V) / sizeof(float);

template <typename V>
[[gnu::always_inline]] inline V Splat(float v) {
  return V{} + v;
}
template <typename V>
[[gnu::always_inline]] inline V Load(const float* p) {
  V r;
  std::memcpy(&r, p, sizeof(r));
  return r;
}
template <typename V>
[[gnu::always_inline]] inline void Store(float* p, V v) {
  std::memcpy(p, &v, sizeof(v));
}
// The lanes' sum, by halving: lane i and lane i + half added, then again over the half
// (three vector adds and shuffles for eight lanes instead of seven dependent scalar adds).
// A fixed order, so every call gives the same bits.
[[gnu::always_inline]] inline float Sum(F4 v) {
  v += __builtin_shufflevector(v, v, 2, 3, 0, 1);
  v += __builtin_shufflevector(v, v, 1, 0, 3, 2);
  return v[0];
}
[[gnu::always_inline]] inline float Sum(F8 v) {
  const F4 lo = __builtin_shufflevector(v, v, 0, 1, 2, 3);
  const F4 hi = __builtin_shufflevector(v, v, 4, 5, 6, 7);
  return Sum(F4(lo + hi));
}
[[gnu::always_inline]] inline float Sum(F16 v) {
  const F8 lo = __builtin_shufflevector(v, v, 0, 1, 2, 3, 4, 5, 6, 7);
  const F8 hi = __builtin_shufflevector(v, v, 8, 9, 10, 11, 12, 13, 14, 15);
  return Sum(F8(lo + hi));
}
template <typename V, typename M = typename MaskOf<V>::type>
[[gnu::always_inline]] inline V Select(M mask, V v) {
  M bits;
  std::memcpy(&bits, &v, sizeof(bits));
  bits &= mask;
  V r;
  std::memcpy(&r, &bits, sizeof(r));
  return r;
}

// a * b + c per lane: two roundings in the four-lane passes, one (a fused multiply-add) in
// the eight-lane ones, which run only where the processor has FMA with AVX2 and are compiled
// to contract it (SCANCLEAN_WIDE_PASS below).
template <typename V>
[[gnu::always_inline]] inline V MulAdd(V a, V b, V c) {
  return a * b + c;
}

// exp(x) for x <= 0 per lane (results below exp(-87) flush to about 1e-38): Cody-Waite
// reduction x = k ln 2 + r, |r| <= ln 2 / 2, and Cephes' degree-7 polynomial for exp(r),
// the scheme of Eigen's vectorised exp (relative error about 2e-7). A pure function of x, so
// every call order gives the same bits.
template <typename V, typename M = typename MaskOf<V>::type>
[[gnu::always_inline]] inline V ExpNonPositive(V x) {
  const V lo = Splat<V>(-87.0f);
  x = x < lo ? lo : x;
  const V magic = Splat<V>(12582912.0f);  // 1.5 * 2^23: adding it rounds to an integer
  V k = MulAdd(x, Splat<V>(1.44269504088896341f), magic);
  k = k - magic;
  V r = MulAdd(k, Splat<V>(-0.693359375f), x);
  r = MulAdd(k, Splat<V>(2.12194440e-4f), r);
  V p = Splat<V>(1.9875691500e-4f);
  p = MulAdd(p, r, Splat<V>(1.3981999507e-3f));
  p = MulAdd(p, r, Splat<V>(8.3334519073e-3f));
  p = MulAdd(p, r, Splat<V>(4.1665795894e-2f));
  p = MulAdd(p, r, Splat<V>(1.6666665459e-1f));
  p = MulAdd(p, r, Splat<V>(5.0000001201e-1f));
  const V e = MulAdd(p, r * r, r) + Splat<V>(1.0f);
  const M bits = (__builtin_convertvector(k, M) + 127) << 23;
  V scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return e * scale;
}

// The candidate-block filter of a gather: the block samples [0, n) within sqrt(r2) of c, in
// block order, as their indices and offsets from c written from out_index, out_x, out_y,
// out_z (which have room for n + 16). With d2, the squared distances to c are taken from
// it (they were computed with Dist2 of the same offsets). Returns the number kept.
// FilterRange does so for the samples [begin, n), appending after the first `kept` outputs.
std::size_t FilterRange(const Block& block, std::size_t begin, std::size_t n,
                        const Eigen::Vector3f& c, float r2, const float* d2, std::size_t kept,
                        std::uint32_t* out_index, float* out_x, float* out_y, float* out_z) {
  for (std::size_t i = begin; i < n; ++i) {
    const float dx = block.px[i] - c.x();
    const float dy = block.py[i] - c.y();
    const float dz = block.pz[i] - c.z();
    out_index[kept] = block.index[i];
    out_x[kept] = dx;
    out_y[kept] = dy;
    out_z[kept] = dz;
    const float dist2 = d2 != nullptr ? d2[i] : Dist2(dx, dy, dz);
    kept += dist2 <= r2 ? 1 : 0;
  }
  return kept;
}

std::size_t FilterBlockScalar(const Block& block, std::size_t n, const Eigen::Vector3f& c, float r2,
                              const float* d2, std::uint32_t* out_index, float* out_x, float* out_y,
                              float* out_z) {
  return FilterRange(block, 0, n, c, r2, d2, 0, out_index, out_x, out_y, out_z);
}

// Eight lanes where the processor has AVX2 and FMA (decided once per process), unless the
// environment sets SCANCLEAN_MLS_NARROW_LANES (so that tests cover the four-lane path on any
// machine).
const bool kWideLanes = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") &&
                        std::getenv("SCANCLEAN_MLS_NARROW_LANES") == nullptr;
// Sixteen lanes for the weight and polynomial passes where the processor also has AVX-512
// (foundation and DQ), unless the environment sets SCANCLEAN_MLS_NARROW_LANES or
// SCANCLEAN_MLS_NO_AVX512 (so that tests cover the eight-lane passes on such a machine).
const bool kWidestLanes = kWideLanes && __builtin_cpu_supports("avx512f") &&
                          __builtin_cpu_supports("avx512dq") &&
                          std::getenv("SCANCLEAN_MLS_NO_AVX512") == nullptr;

std::size_t PassLanes() { return kWidestLanes ? 16 : 8; }

#if defined(__x86_64__)
// For each 8-bit lane mask, the lanes set in it in ascending order (the rest 0), so that one
// permutation moves the kept lanes of eight samples to the front.
struct CompactTable {
  alignas(8) std::uint8_t lanes[256][8];
  constexpr CompactTable() : lanes() {
    for (int mask = 0; mask < 256; ++mask) {
      int k = 0;
      for (int lane = 0; lane < 8; ++lane) {
        if (mask & (1 << lane)) lanes[mask][k++] = static_cast<std::uint8_t>(lane);
      }
    }
  }
};
constexpr CompactTable kCompact;

// FilterBlockScalar eight samples at a time (the same offsets, distances and order).
[[gnu::target("avx2")]] std::size_t FilterBlock8(const Block& block, std::size_t n,
                                                 const Eigen::Vector3f& c, float r2,
                                                 const float* d2, std::uint32_t* out_index,
                                                 float* out_x, float* out_y, float* out_z) {
  const __m256 cx = _mm256_set1_ps(c.x()), cy = _mm256_set1_ps(c.y()), cz = _mm256_set1_ps(c.z());
  const __m256 radius2 = _mm256_set1_ps(r2);
  const float* px = block.px.data();
  const float* py = block.py.data();
  const float* pz = block.pz.data();
  const std::uint32_t* index = block.index.data();
  std::size_t kept = 0;
  std::size_t i = 0;
  for (; i + 8 <= n; i += 8) {
    const __m256 dx = _mm256_sub_ps(_mm256_loadu_ps(px + i), cx);
    const __m256 dy = _mm256_sub_ps(_mm256_loadu_ps(py + i), cy);
    const __m256 dz = _mm256_sub_ps(_mm256_loadu_ps(pz + i), cz);
    // Dist2's order: (dx dx + dy dy) + dz dz, no fused multiply-add.
    const __m256 dist2 =
        d2 != nullptr ? _mm256_loadu_ps(d2 + i)
                      : _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy)),
                                      _mm256_mul_ps(dz, dz));
    const int mask = _mm256_movemask_ps(_mm256_cmp_ps(dist2, radius2, _CMP_LE_OQ));
    if (mask == 0) continue;
    const __m256i perm = _mm256_cvtepu8_epi32(
        _mm_loadl_epi64(reinterpret_cast<const __m128i*>(kCompact.lanes[mask])));
    _mm256_storeu_ps(out_x + kept, _mm256_permutevar8x32_ps(dx, perm));
    _mm256_storeu_ps(out_y + kept, _mm256_permutevar8x32_ps(dy, perm));
    _mm256_storeu_ps(out_z + kept, _mm256_permutevar8x32_ps(dz, perm));
    const __m256i ids = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(index + i));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out_index + kept),
                        _mm256_permutevar8x32_epi32(ids, perm));
    kept += static_cast<std::size_t>(__builtin_popcount(static_cast<unsigned>(mask)));
  }
  return FilterRange(block, i, n, c, r2, d2, kept, out_index, out_x, out_y, out_z);
}

// AVX-512 kernels whose distances must have Dist2's bits: AVX-512 brings fused multiply-adds,
// which GCC would contract the separate multiplies and adds into.
#if defined(__clang__)
#define SCANCLEAN_EXACT_AVX512 gnu::target("avx512f,avx512dq")
#else
#define SCANCLEAN_EXACT_AVX512 gnu::target("avx512f,avx512dq"), gnu::optimize("fp-contract=off")
#endif

// Dist2 of sixteen offsets at once, with its bits.
[[SCANCLEAN_EXACT_AVX512, gnu::always_inline]] inline __m512 Dist2x16(__m512 dx, __m512 dy,
                                                                      __m512 dz) {
  return _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(dx, dx), _mm512_mul_ps(dy, dy)),
                       _mm512_mul_ps(dz, dz));
}

// Appends the lanes of `mask` of the offsets and indices after the first `kept` outputs (the
// kept lanes compressed within a register, then stored whole: the outputs have room for
// kept + 16); returns the new count.
[[SCANCLEAN_EXACT_AVX512, gnu::always_inline]] inline std::size_t Keep16(
    __mmask16 mask, __m512 dx, __m512 dy, __m512 dz, __m512i ids, std::size_t kept,
    std::uint32_t* out_index, float* out_x, float* out_y, float* out_z) {
  _mm512_storeu_ps(out_x + kept, _mm512_maskz_compress_ps(mask, dx));
  _mm512_storeu_ps(out_y + kept, _mm512_maskz_compress_ps(mask, dy));
  _mm512_storeu_ps(out_z + kept, _mm512_maskz_compress_ps(mask, dz));
  _mm512_storeu_si512(out_index + kept, _mm512_maskz_compress_epi32(mask, ids));
  return kept + static_cast<std::size_t>(__builtin_popcount(static_cast<unsigned>(mask)));
}

// FilterBlockScalar sixteen samples at a time (AVX-512; out_* have room for n + 16).
[[SCANCLEAN_EXACT_AVX512]] std::size_t FilterBlock16(const Block& block, std::size_t n,
                                                     const Eigen::Vector3f& c, float r2,
                                                     const float* d2, std::uint32_t* out_index,
                                                     float* out_x, float* out_y, float* out_z) {
  const __m512 cx = _mm512_set1_ps(c.x()), cy = _mm512_set1_ps(c.y()), cz = _mm512_set1_ps(c.z());
  const __m512 radius2 = _mm512_set1_ps(r2);
  const float* px = block.px.data();
  const float* py = block.py.data();
  const float* pz = block.pz.data();
  const std::uint32_t* index = block.index.data();
  std::size_t kept = 0;
  std::size_t i = 0;
  for (; i + 16 <= n; i += 16) {
    const __m512 dx = _mm512_sub_ps(_mm512_loadu_ps(px + i), cx);
    const __m512 dy = _mm512_sub_ps(_mm512_loadu_ps(py + i), cy);
    const __m512 dz = _mm512_sub_ps(_mm512_loadu_ps(pz + i), cz);
    const __m512 dist2 = d2 != nullptr ? _mm512_loadu_ps(d2 + i) : Dist2x16(dx, dy, dz);
    const __mmask16 mask = _mm512_cmp_ps_mask(dist2, radius2, _CMP_LE_OQ);
    if (mask == 0) continue;
    kept = Keep16(mask, dx, dy, dz, _mm512_loadu_si512(index + i), kept, out_index, out_x, out_y,
                  out_z);
  }
  return FilterRange(block, i, n, c, r2, d2, kept, out_index, out_x, out_y, out_z);
}

// The samples [begin, end) of the coordinate arrays xs, ys, zs within sqrt(r2) of c, in
// order, appended after the first `kept` outputs as their indices and offsets from c (the
// outputs have room for kept + (end - begin) + 16); returns the new count. The same offsets,
// distances and order as Gather's scalar loop.
[[SCANCLEAN_EXACT_AVX512]] std::size_t TakeRange16(const float* xs, const float* ys,
                                                   const float* zs, std::uint32_t begin,
                                                   std::uint32_t end, const Eigen::Vector3f& c,
                                                   float r2, std::size_t kept,
                                                   std::uint32_t* out_index, float* out_x,
                                                   float* out_y, float* out_z) {
  const __m512 cx = _mm512_set1_ps(c.x()), cy = _mm512_set1_ps(c.y()), cz = _mm512_set1_ps(c.z());
  const __m512 radius2 = _mm512_set1_ps(r2);
  const __m512i step = _mm512_set1_epi32(16);
  __m512i ids =
      _mm512_add_epi32(_mm512_set1_epi32(static_cast<int>(begin)),
                       _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15));
  for (std::uint32_t i = begin; i < end; i += 16) {
    const __mmask16 live =
        end - i >= 16 ? __mmask16{0xffff} : static_cast<__mmask16>((1u << (end - i)) - 1u);
    const __m512 dx = _mm512_sub_ps(_mm512_maskz_loadu_ps(live, xs + i), cx);
    const __m512 dy = _mm512_sub_ps(_mm512_maskz_loadu_ps(live, ys + i), cy);
    const __m512 dz = _mm512_sub_ps(_mm512_maskz_loadu_ps(live, zs + i), cz);
    const __mmask16 mask = _mm512_mask_cmp_ps_mask(live, Dist2x16(dx, dy, dz), radius2, _CMP_LE_OQ);
    if (mask != 0) kept = Keep16(mask, dx, dy, dz, ids, kept, out_index, out_x, out_y, out_z);
    ids = _mm512_add_epi32(ids, step);
  }
  return kept;
}
#undef SCANCLEAN_EXACT_AVX512

// The block's squared distances to x into d2 (Dist2 of the same offsets), and those within
// sqrt(r2), in block order, into `near` (room for n + 8); returns how many are near.
[[gnu::target("avx2")]] std::size_t DistancePass8(const Block& block, std::size_t n,
                                                  const Eigen::Vector3f& x, float r2, float* d2,
                                                  float* near) {
  const __m256 cx = _mm256_set1_ps(x.x()), cy = _mm256_set1_ps(x.y()), cz = _mm256_set1_ps(x.z());
  const __m256 radius2 = _mm256_set1_ps(r2);
  const float* px = block.px.data();
  const float* py = block.py.data();
  const float* pz = block.pz.data();
  std::size_t kept = 0;
  std::size_t i = 0;
  for (; i + 8 <= n; i += 8) {
    const __m256 dx = _mm256_sub_ps(_mm256_loadu_ps(px + i), cx);
    const __m256 dy = _mm256_sub_ps(_mm256_loadu_ps(py + i), cy);
    const __m256 dz = _mm256_sub_ps(_mm256_loadu_ps(pz + i), cz);
    const __m256 dist2 = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy)),
                                       _mm256_mul_ps(dz, dz));
    _mm256_storeu_ps(d2 + i, dist2);
    const int mask = _mm256_movemask_ps(_mm256_cmp_ps(dist2, radius2, _CMP_LE_OQ));
    if (mask == 0) continue;
    const __m256i perm = _mm256_cvtepu8_epi32(
        _mm_loadl_epi64(reinterpret_cast<const __m128i*>(kCompact.lanes[mask])));
    _mm256_storeu_ps(near + kept, _mm256_permutevar8x32_ps(dist2, perm));
    kept += static_cast<std::size_t>(__builtin_popcount(static_cast<unsigned>(mask)));
  }
  for (; i < n; ++i) {
    const float dist2 = Dist2(px[i] - x.x(), py[i] - x.y(), pz[i] - x.z());
    d2[i] = dist2;
    near[kept] = dist2;
    kept += dist2 <= r2 ? 1 : 0;
  }
  return kept;
}

// The m smallest of d[0, n) ascending into out (m <= n <= kRankMax; finite entries): a
// sorted list of m values in blocks of eight lanes, each entry below the list's last
// inserted by moving the whole list up one lane from the first value above it (no
// data-dependent loop: a fixed few instructions per block). Equal values are
// interchangeable, so the values are those of any other selection.
constexpr std::size_t kRankMax = 64;
[[gnu::target("avx2")]] void SmallestSorted8(const float* d, std::size_t n, std::size_t m,
                                             float* out) {
  constexpr std::size_t kBlocks = kRankMax / 8;
  alignas(32) float list[kRankMax];
  const std::size_t blocks = (m + 7) / 8;
  for (std::size_t j = 0; j < blocks * 8; ++j) list[j] = std::numeric_limits<float>::infinity();
  const __m256i up = _mm256_setr_epi32(7, 0, 1, 2, 3, 4, 5, 6);
  const __m256i last = _mm256_set1_epi32(7);
  float worst = std::numeric_limits<float>::infinity();
  static_assert(kBlocks * 8 == kRankMax);
  for (std::size_t i = 0; i < n; ++i) {
    if (!(d[i] < worst)) continue;
    const __m256 key = _mm256_set1_ps(d[i]);
    __m256 carry = _mm256_setzero_ps();
    __m256 carry_above = _mm256_setzero_ps();
    for (std::size_t b = 0; b < blocks; ++b) {
      const __m256 v = _mm256_load_ps(list + 8 * b);
      const __m256 above = _mm256_cmp_ps(v, key, _CMP_GT_OQ);
      const __m256 previous = _mm256_blend_ps(_mm256_permutevar8x32_ps(v, up), carry, 0x01);
      const __m256 previous_above =
          _mm256_blend_ps(_mm256_permutevar8x32_ps(above, up), carry_above, 0x01);
      const __m256 moved = _mm256_blendv_ps(key, previous, previous_above);
      _mm256_store_ps(list + 8 * b, _mm256_blendv_ps(v, moved, above));
      carry = _mm256_permutevar8x32_ps(v, last);
      carry_above = _mm256_permutevar8x32_ps(above, last);
    }
    worst = list[m - 1];
  }
  std::copy(list, list + m, out);
}
#endif

Scratch& ThreadScratch() {
  thread_local Scratch scratch;
  return scratch;
}

}  // namespace

const OptionList<MlsOptions>& MlsOptionList() {
  static const auto* const list = new OptionList<MlsOptions>(
      OptionList<MlsOptions>()
          .Int("degree", &MlsOptions::degree, OptionRange::Closed(1, 2),
               "MLS polynomial degree: 1 (the reference plane) or 2")
          .Bool("shrink", &MlsOptions::shrink,
                "1 = degree 2 blended towards the plane fit where noise hides the curvature")
          .Real("h", &MlsOptions::h, OptionRange::AtLeast(0),
                "MLS Gaussian scale; auto (or 0): per point, as h_scale says")
          .Unit("world units")
          .AutoAt(0)
          .Real("h_scale", &MlsOptions::h_scale, OptionRange::Closed(0, 100),
                "with h auto: the paper's adaptive h as this multiple of the k-neighbour "
                "spacing; auto (or 0): h chosen per region from the data (least "
                "cross-validated prediction error)")
          .Unit("spacings")
          .AutoAt(0)
          .Int("k", &MlsOptions::k, OptionRange::Closed(MlsOptions::kMinK, MlsOptions::kMaxK),
               "neighbours of the adaptive h estimate")
          .Unit("points")
          .Real("cutoff", &MlsOptions::cutoff, OptionRange::Closed(1, 6),
                "support radius: samples beyond cutoff x h (weights below exp(-cutoff^2)) are "
                "dropped")
          .Unit("multiples of h")
          .Int("max_iterations", &MlsOptions::max_iterations, OptionRange::Closed(1, 1000),
               "reference-plane iterations at most")
          .Real("tolerance", &MlsOptions::tolerance, OptionRange::Open(0, 1),
                "reference-plane convergence: moves below tolerance x h")
          .Unit("multiples of h"));
  return *list;
}

absl::Status Validate(const MlsOptions& options) {
  return MlsOptionList().Validate(options, "mls.");
}

void MlsStats::Add(MlsOutcome outcome) {
  switch (outcome) {
    case MlsOutcome::kProjected:
      ++projected;
      break;
    case MlsOutcome::kNotConverged:
      ++not_converged;
      break;
    case MlsOutcome::kPlaneFallback:
      ++plane_fallback;
      break;
    case MlsOutcome::kUnchanged:
      ++unchanged;
      break;
  }
}

void MlsStats::Merge(const MlsStats& other) {
  projected += other.projected;
  not_converged += other.not_converged;
  plane_fallback += other.plane_fallback;
  unchanged += other.unchanged;
}

// The h chosen from the data: per region cell, log h, blended between the regions around a
// point with Gaussian weights of the distance to their probes' centroid (so that h varies
// smoothly over the surface).
struct ScaleField {
  float cell = 0.0f;
  Eigen::Vector3f origin = Eigen::Vector3f::Zero();
  absl::flat_hash_map<std::uint64_t, std::uint32_t> region_of;  // cell key -> region
  std::vector<Eigen::Vector3f> centre;                          // per region
  std::vector<float> log_h;                                     // per region
  float fallback_log_h = 0.0f;  // the median, where no region is near

  bool empty() const { return log_h.empty(); }
  static std::uint64_t Key(std::int64_t ix, std::int64_t iy, std::int64_t iz) {
    constexpr std::int64_t kBias = std::int64_t{1} << 20;
    constexpr std::uint64_t kMask = (std::uint64_t{1} << 21) - 1;
    return (static_cast<std::uint64_t>(ix + kBias) & kMask) |
           ((static_cast<std::uint64_t>(iy + kBias) & kMask) << 21) |
           ((static_cast<std::uint64_t>(iz + kBias) & kMask) << 42);
  }
  std::array<std::int64_t, 3> CellOf(const Eigen::Vector3f& x) const {
    std::array<std::int64_t, 3> c;
    for (int a = 0; a < 3; ++a) {
      const float v = std::floor((x[a] - origin[a]) / cell);
      c[a] = static_cast<std::int64_t>(std::clamp(v, -1e6f, 1e6f));
    }
    return c;
  }
  // h at x (scan units).
  double At(const Eigen::Vector3f& x) const {
    const std::array<std::int64_t, 3> c = CellOf(x);
    const float inv_width2 = 1.0f / (0.36f * cell * cell);  // Gaussian of width 0.6 cells
    double sum_w = 0.0, sum = 0.0;
    for (int dz = -1; dz <= 1; ++dz) {
      for (int dy = -1; dy <= 1; ++dy) {
        for (int dx = -1; dx <= 1; ++dx) {
          const auto it = region_of.find(Key(c[0] + dx, c[1] + dy, c[2] + dz));
          if (it == region_of.end()) continue;
          const double w = std::exp(-(x - centre[it->second]).squaredNorm() * inv_width2);
          sum_w += w;
          sum += w * log_h[it->second];
        }
      }
    }
    return std::exp(sum_w > 1e-30 ? sum / sum_w : fallback_log_h);
  }
};

// A probe projection of the scale choice: its h and tolerance, and optionally one sample
// (an index into the surface's positions) moved to `sample_at`.
struct ProbeControl {
  double h = 0.0;
  double tolerance = 0.0;
  std::int64_t sample = -1;
  Eigen::Vector3f sample_at = Eigen::Vector3f::Zero();
};

// What a probe projection reports: the height of x above the fitted surface along the
// reference plane's normal, and the noise variance estimate of the degree-2 fit (residual over
// effective degrees of freedom; < 0: none).
struct ProbeFit {
  double residual = 0.0;
  double noise2 = -1.0;
};

struct MlsSurface::Impl {
  MlsOptions options;
  std::uint64_t id = 0;
  std::once_flag index_once;
  // Samples sorted by grid cell (ties in a fixed order), so that a cell's samples are
  // contiguous.
  std::vector<Eigen::Vector3f> positions;
  std::vector<Eigen::Vector3f> normals;  // empty when the set has none
  std::vector<Slot> slots;
  // The samples under their PointSet slots (Neighbor::slot = slot): the adaptive-h queries
  // and index().
  KdIndex slot_index;  // built by index() on first use
  // A uniform grid over the samples for the support gathers: cell c holds
  // positions[cell_begin[c], cell_begin[c + 1]).
  Eigen::AlignedBox3f bounds;
  Eigen::Vector3f grid_origin = Eigen::Vector3f::Zero();
  float cell_size = 1.0f;
  float inv_cell_size = 1.0f;
  // Adaptive h: a radius that usually holds the k nearest samples (1.5x the median distance
  // of the probes' k-th neighbour), tried first; 0 when unknown.
  float knn_reach = 0.0f;
  std::vector<std::uint64_t> cell_keys;  // key of each cell, ascending
  // Cells of the bounds per axis, and whether their dense index (x fastest, then y, then z,
  // the order of the keys) fits 32 bits.
  std::int64_t dims[3] = {1, 1, 1};
  bool dense_cells = false;
  std::vector<std::uint32_t> cell_begin;
  // The positions again as structure of arrays (the candidate blocks copy from them).
  std::vector<float> xs, ys, zs;

  std::uint64_t KeyOf(std::int64_t ix, std::int64_t iy, std::int64_t iz) const {
    return static_cast<std::uint64_t>(ix) | (static_cast<std::uint64_t>(iy) << kKeyBits) |
           (static_cast<std::uint64_t>(iz) << (2 * kKeyBits));
  }
  // The cell's dense index (valid when dense_cells).
  std::uint64_t DenseIndex(std::int64_t ix, std::int64_t iy, std::int64_t iz) const {
    return static_cast<std::uint64_t>(ix + dims[0] * (iy + dims[1] * iz));
  }
  std::int64_t CellCoord(float value, int axis) const {
    const float c = std::floor((value - grid_origin[axis]) * inv_cell_size);
    if (!(c > 0.0f)) return 0;
    return c >= static_cast<float>(kMaxCoord) ? kMaxCoord : static_cast<std::int64_t>(c);
  }
  void BuildGrid(float cell, int threads);
  // The samples within `radius` of `center`, in a fixed order, into the scratch buffers.
  void Gather(const Eigen::Vector3f& center, float radius, Scratch* scratch) const;
  // The candidate block of x's cell into scratch->block (kept when it is already there);
  // returns the radius of the ball around x whose samples are all in the block (<= 0: none).
  float BlockFor(const Eigen::Vector3f& x, Scratch* scratch) const;
  // The mean distance from x to its min(k, samples) nearest samples (0 without samples), from
  // the block when its guaranteed ball holds k of them, else from widening gathers. With
  // `kth`, the distance of the k-th (or farthest) of them.
  // With `prefiltered`, scratch->knn already holds the block's squared distances within
  // knn_reach (knn_reach < covered), in block order.
  double MeanKnnDistance(const Eigen::Vector3f& x, float covered, Scratch* scratch,
                         float* kth = nullptr, bool prefiltered = false) const;
  MlsProjection Project(const Eigen::Vector3f& x,
                        const std::optional<Eigen::Vector3f>& hint) const {
    return ProjectWith(x, hint, nullptr, nullptr);
  }
  // Project, or with `probe` a probe projection (its h and tolerance, one sample moved); with
  // `fit`, what the scale choice needs of the fit at x.
  MlsProjection ProjectWith(const Eigen::Vector3f& x, const std::optional<Eigen::Vector3f>& hint,
                            const ProbeControl* probe, ProbeFit* fit) const;
  // Whether h comes from the data, and the field holds it.
  bool FieldScale() const {
    return !(options.h > 0.0) && !(options.h_scale > 0.0) && !field.empty();
  }
  // The mean distance from x to its k nearest samples (0 without samples).
  double SpacingAt(const Eigen::Vector3f& x, Scratch* scratch) const;
  // Chooses the scale field from the data (MlsScaleReport); leaves it empty for surfaces of
  // fewer than kMinScaleSamples samples.
  void ChooseScales(int threads);

  ScaleField field;
  MlsScaleReport scale_report;

  static constexpr int kKeyBits = 21;
  static constexpr std::int64_t kMaxCoord = (std::int64_t{1} << kKeyBits) - 1;
};

void MlsSurface::Impl::BuildGrid(float cell, int threads) {
  const std::size_t n = positions.size();
  bounds.setEmpty();
  for (const Eigen::Vector3f& p : positions) bounds.extend(p);
  grid_origin = bounds.min();
  const float extent = bounds.sizes().maxCoeff();
  const float floor = extent / static_cast<float>(kMaxCoord - 1);
  if (!(cell > 0.0f) || !std::isfinite(cell)) cell = extent > 0.0f ? extent / 64.0f : 1.0f;
  cell_size = std::max({cell, floor, std::numeric_limits<float>::min()});
  inv_cell_size = 1.0f / cell_size;
  if (n < kParallelBuild) threads = 1;
  // The samples sorted by cell (keys ascending, each cell's samples in storage order): a
  // stable radix sort of (dense cell index << 32 | sample), the dense index numbering the
  // cells of the bounds in key order (x fastest, then y, then z).
  for (int a = 0; a < 3; ++a) dims[a] = CellCoord(bounds.max()[a], a) + 1;
  // The dense index must leave the top value free (SpatialOrder's "last").
  dense_cells =
      static_cast<double>(dims[0]) * static_cast<double>(dims[1]) * static_cast<double>(dims[2]) <
      4294967295.0;
  std::vector<std::uint64_t> order(n);
  ParallelFor(n, 1 << 14, threads, nullptr, [&](std::size_t begin, std::size_t end) {
    for (std::size_t i = begin; i < end; ++i) {
      const Eigen::Vector3f& p = positions[i];
      const std::int64_t ix = CellCoord(p.x(), 0), iy = CellCoord(p.y(), 1),
                         iz = CellCoord(p.z(), 2);
      order[i] = dense_cells ? DenseIndex(ix, iy, iz) << 32 | i : KeyOf(ix, iy, iz);
    }
  });
  std::vector<std::uint32_t> sample_of(n);
  cell_keys.clear();
  cell_begin.clear();
  auto add_cell = [&](std::uint64_t key, std::size_t begin) {
    cell_keys.push_back(key);
    cell_begin.push_back(static_cast<std::uint32_t>(begin));
  };
  if (dense_cells) {
    SortByHighWord(&order);
    for (std::size_t t = 0; t < n; ++t) {
      const std::uint64_t index = order[t] >> 32;
      if (t == 0 || index != order[t - 1] >> 32) {
        const std::uint64_t row = index / static_cast<std::uint64_t>(dims[0]);
        add_cell(KeyOf(static_cast<std::int64_t>(index % static_cast<std::uint64_t>(dims[0])),
                       static_cast<std::int64_t>(row % static_cast<std::uint64_t>(dims[1])),
                       static_cast<std::int64_t>(row / static_cast<std::uint64_t>(dims[1]))),
                 t);
      }
      sample_of[t] = static_cast<std::uint32_t>(order[t] & 0xffffffffu);
    }
  } else {
    // Keys too wide for a dense index (a huge extent over a tiny cell): (key, sample) pairs.
    std::vector<std::uint32_t> by_key(n);
    std::iota(by_key.begin(), by_key.end(), 0u);
    std::stable_sort(by_key.begin(), by_key.end(),
                     [&](std::uint32_t a, std::uint32_t b) { return order[a] < order[b]; });
    for (std::size_t t = 0; t < n; ++t) {
      const std::uint64_t key = order[by_key[t]];
      if (t == 0 || key != order[by_key[t - 1]]) add_cell(key, t);
      sample_of[t] = by_key[t];
    }
  }
  cell_begin.push_back(static_cast<std::uint32_t>(n));
  std::vector<Eigen::Vector3f> sorted_positions(n);
  std::vector<Eigen::Vector3f> sorted_normals(normals.empty() ? 0 : n);
  std::vector<Slot> sorted_slots(n);
  xs.resize(n);
  ys.resize(n);
  zs.resize(n);
  ParallelFor(n, 1 << 14, threads, nullptr, [&](std::size_t begin, std::size_t end) {
    for (std::size_t t = begin; t < end; ++t) {
      const std::uint32_t i = sample_of[t];
      const Eigen::Vector3f& p = positions[i];
      sorted_positions[t] = p;
      if (!normals.empty()) sorted_normals[t] = normals[i];
      sorted_slots[t] = slots[i];
      xs[t] = p.x();
      ys[t] = p.y();
      zs[t] = p.z();
    }
  });
  positions.swap(sorted_positions);
  normals.swap(sorted_normals);
  slots.swap(sorted_slots);
}

void MlsSurface::Impl::Gather(const Eigen::Vector3f& center, float radius, Scratch* scratch) const {
  scratch->Clear();
  const float r2 = radius * radius;
  // Branch-free: every candidate is written at the end of the buffers, which advance only
  // past the ones inside the ball.
  auto take = [&](std::uint32_t begin, std::uint32_t end) {
    std::size_t kept = scratch->index.size();
    const std::size_t room = kept + (end - begin) + kLanes;
    scratch->index.resize(room);
    scratch->gx.resize(room);
    scratch->gy.resize(room);
    scratch->gz.resize(room);
    std::uint32_t* index = scratch->index.data();
    float* gx = scratch->gx.data();
    float* gy = scratch->gy.data();
    float* gz = scratch->gz.data();
#if defined(__x86_64__)
    if (kWidestLanes) {
      kept = TakeRange16(xs.data(), ys.data(), zs.data(), begin, end, center, r2, kept, index, gx,
                         gy, gz);
      scratch->index.resize(kept);
      scratch->gx.resize(kept);
      scratch->gy.resize(kept);
      scratch->gz.resize(kept);
      return;
    }
#endif
    for (std::uint32_t i = begin; i < end; ++i) {
      const Eigen::Vector3f d = positions[i] - center;
      index[kept] = i;
      gx[kept] = d.x();
      gy[kept] = d.y();
      gz[kept] = d.z();
      kept += Dist2(d.x(), d.y(), d.z()) <= r2 ? 1 : 0;
    }
    scratch->index.resize(kept);
    scratch->gx.resize(kept);
    scratch->gy.resize(kept);
    scratch->gz.resize(kept);
  };
  std::int64_t lo[3];
  std::int64_t hi[3];
  double visits = 1.0;
  for (int a = 0; a < 3; ++a) {
    lo[a] = CellCoord(center[a] - radius, a);
    hi[a] = CellCoord(center[a] + radius, a);
    visits *= static_cast<double>(hi[a] - lo[a] + 1);
  }
  if (visits > static_cast<double>(cell_begin.size())) {
    take(0, static_cast<std::uint32_t>(positions.size()));
    scratch->Pad(3.0f * radius);
    return;
  }
  // Row by row (fixed y and z): the row's cells within [lo, hi] in x are a run of the
  // key-ordered cells, their samples one run of the storage.
  for (std::int64_t iz = lo[2]; iz <= hi[2]; ++iz) {
    for (std::int64_t iy = lo[1]; iy <= hi[1]; ++iy) {
      const std::uint64_t first = KeyOf(lo[0], iy, iz);
      const std::uint64_t last = KeyOf(hi[0], iy, iz);
      auto at = std::lower_bound(cell_keys.begin(), cell_keys.end(), first);
      auto end = at;
      while (end != cell_keys.end() && *end <= last) ++end;
      if (end == at) continue;
      take(cell_begin[at - cell_keys.begin()], cell_begin[end - cell_keys.begin()]);
    }
  }
  // Pads lie 3 radii from the centre on every axis: outside the cutoff ball of every pass,
  // whose centre stays within the gathered ball.
  scratch->Pad(3.0f * radius);
}

MlsSurface::MlsSurface() : impl_(std::make_unique<Impl>()) {}
MlsSurface::~MlsSurface() = default;
MlsSurface::MlsSurface(MlsSurface&&) noexcept = default;
MlsSurface& MlsSurface::operator=(MlsSurface&&) noexcept = default;

absl::StatusOr<MlsSurface> MlsSurface::Build(const PointSet& points, std::span<const Slot> slots,
                                             const MlsOptions& options, int threads) {
  if (absl::Status status = Validate(options); !status.ok()) return status;
  MlsSurface surface;
  Impl& impl = *surface.impl_;
  impl.options = options;
  const auto positions = points.positions();
  const bool with_normals = points.has_normals();
  auto is_sample = [&](Slot slot) {
    return slot < points.slot_count() && points.is_live(slot) && positions[slot].allFinite();
  };
  // In chunks: count the samples of each, then copy each chunk's to its place.
  constexpr std::size_t kChunk = 1 << 14;
  const std::size_t chunks = (slots.size() + kChunk - 1) / kChunk;
  const int copy_threads = slots.size() < kParallelBuild ? 1 : threads;
  std::vector<std::size_t> first(chunks + 1, 0);
  ParallelFor(chunks, 1, copy_threads, nullptr, [&](std::size_t begin, std::size_t end) {
    for (std::size_t c = begin; c < end; ++c) {
      const std::size_t stop = std::min(slots.size(), (c + 1) * kChunk);
      for (std::size_t i = c * kChunk; i < stop; ++i) first[c + 1] += is_sample(slots[i]) ? 1 : 0;
    }
  });
  for (std::size_t c = 0; c < chunks; ++c) first[c + 1] += first[c];
  impl.positions.resize(first[chunks]);
  impl.slots.resize(first[chunks]);
  if (with_normals) impl.normals.resize(first[chunks]);
  ParallelFor(chunks, 1, copy_threads, nullptr, [&](std::size_t begin, std::size_t end) {
    for (std::size_t c = begin; c < end; ++c) {
      const std::size_t stop = std::min(slots.size(), (c + 1) * kChunk);
      std::size_t to = first[c];
      for (std::size_t i = c * kChunk; i < stop; ++i) {
        const Slot slot = slots[i];
        if (!is_sample(slot)) continue;
        impl.positions[to] = positions[slot];
        impl.slots[to] = slot;
        if (with_normals) {
          const Eigen::Vector3f& n = points.normals()[slot];
          impl.normals[to] = n.allFinite() ? n : Eigen::Vector3f::Zero();
        }
        ++to;
      }
    }
  });
  impl.id = next_surface_id.fetch_add(1);
  if (impl.positions.empty()) return surface;
  // Grid cells as wide as the gathered ball of a typical projection, so that the 3x3x3 block
  // around a query's cell holds its support: the global h, or the 90th percentile of the
  // adaptive h of evenly strided samples (their k nearest found on a provisional grid of
  // about four spacings of a surface filling the bounding box).
  double h = options.h;
  if (!(h > 0.0)) {
    Eigen::AlignedBox3f box;
    for (const Eigen::Vector3f& p : impl.positions) box.extend(p);
    const float extent = box.sizes().maxCoeff();
    impl.BuildGrid(4.0f * extent / std::sqrt(static_cast<float>(impl.positions.size())), threads);
    constexpr std::size_t kProbes = 256;
    const std::size_t stride = std::max<std::size_t>(1, impl.positions.size() / kProbes);
    const std::size_t probes = (impl.positions.size() + stride - 1) / stride;
    std::vector<double> means(probes, 0.0);
    std::vector<float> kth_of(probes, 0.0f);
    ParallelFor(probes, 16, threads, nullptr, [&](std::size_t begin, std::size_t end) {
      Scratch& scratch = ThreadScratch();
      for (std::size_t j = begin; j < end; ++j) {
        means[j] = impl.MeanKnnDistance(impl.positions[j * stride], 0.0f, &scratch, &kth_of[j]);
      }
    });
    std::vector<double> hs;
    std::vector<float> kths;
    const bool from_data = !(options.h_scale > 0.0);
    const double factor = from_data ? kFallbackHScale : options.h_scale;
    for (std::size_t j = 0; j < probes; ++j) {
      if (means[j] > 0.0) hs.push_back(factor * means[j]);
      if (kth_of[j] > 0.0f) kths.push_back(kth_of[j]);
    }
    if (!kths.empty()) {
      std::nth_element(kths.begin(), kths.begin() + kths.size() / 2, kths.end());
      impl.knn_reach = 1.5f * kths[kths.size() / 2];
    }
    h = 0.0;
    if (!hs.empty()) {
      const std::size_t p90 = std::min(hs.size() - 1, hs.size() * 9 / 10);
      std::nth_element(hs.begin(), hs.begin() + p90, hs.end());
      h = hs[p90];
    }
    if (from_data && impl.positions.size() >= kMinScaleSamples && h > 0.0) {
      // The probes' projections at the candidate scales use a grid for a middle candidate;
      // the final grid fits the chosen scales.
      impl.BuildGrid(static_cast<float>(1.05 * kGatherSlack * options.cutoff * h), threads);
      impl.ChooseScales(threads);
      if (!impl.field.empty()) {
        std::vector<float> chosen = impl.field.log_h;
        const std::size_t p90 = std::min(chosen.size() - 1, chosen.size() * 9 / 10);
        std::nth_element(chosen.begin(), chosen.begin() + p90, chosen.end());
        h = std::exp(static_cast<double>(chosen[p90]));
      }
    } else if (from_data) {
      impl.scale_report.from_data = true;
    }
  }
  // 5 % wider than the gathered ball, so that a query near its cell's face still has the
  // whole ball inside the block.
  impl.BuildGrid(static_cast<float>(1.05 * kGatherSlack * options.cutoff * h), threads);
  return surface;
}

const MlsOptions& MlsSurface::options() const { return impl_->options; }
const MlsScaleReport& MlsSurface::scale_report() const { return impl_->scale_report; }
double MlsSurface::ChosenH(const Eigen::Vector3f& x) const {
  return impl_->FieldScale() ? impl_->field.At(x) : 0.0;
}

double MlsSurface::Impl::SpacingAt(const Eigen::Vector3f& x, Scratch* scratch) const {
  const float covered = BlockFor(x, scratch);
  Block& block = scratch->block;
  const std::size_t n = block.index.size();
  block.d2.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    block.d2[i] = Dist2(block.px[i] - x.x(), block.py[i] - x.y(), block.pz[i] - x.z());
  }
  return MeanKnnDistance(x, covered, scratch);
}

void MlsSurface::Impl::ChooseScales(int threads) {
  scale_report = MlsScaleReport{};
  scale_report.from_data = true;
  field = ScaleField{};
  for (int j = 0; j < kScaleLevels; ++j) {
    scale_report.levels.push_back(kFirstScale * std::pow(kScaleStep, j));
  }
  const std::size_t n = positions.size();
  if (n < kMinScaleSamples) return;
  // Probes: about one sample in `stride`, picked by a hash of its position and put in the
  // order of their positions, so that the choice does not depend on the order of the samples.
  const std::size_t wanted =
      std::clamp(n / kScaleProbeShare, std::min(n, kMinScaleProbes), kMaxScaleProbes);
  const std::size_t stride = std::max<std::size_t>(1, n / wanted);
  auto bits = [](float v) {
    std::uint32_t b;
    std::memcpy(&b, &v, sizeof b);
    return static_cast<std::uint64_t>(b);
  };
  std::vector<std::uint32_t> probe;
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Vector3f& p = positions[i];
    const std::uint64_t key =
        SplitMix64(SplitMix64(SplitMix64(bits(p.x())) ^ bits(p.y())) ^ bits(p.z()));
    if (key % stride == 0) probe.push_back(static_cast<std::uint32_t>(i));
  }
  std::sort(probe.begin(), probe.end(), [&](std::uint32_t a, std::uint32_t b) {
    const Eigen::Vector3f& pa = positions[a];
    const Eigen::Vector3f& pb = positions[b];
    if (pa.x() != pb.x()) return pa.x() < pb.x();
    if (pa.y() != pb.y()) return pa.y() < pb.y();
    return pa.z() < pb.z();
  });
  const std::size_t count = probe.size();
  std::vector<double> spacing(count, 0.0);
  ParallelFor(count, 64, threads, nullptr, [&](std::size_t begin, std::size_t end) {
    Scratch& scratch = ThreadScratch();
    for (std::size_t j = begin; j < end; ++j) {
      spacing[j] = SpacingAt(positions[probe[j]], &scratch);
    }
  });
  std::vector<double> positive;
  for (double v : spacing) {
    if (v > 0.0 && std::isfinite(v)) positive.push_back(v);
  }
  if (positive.size() < 16) return;
  std::nth_element(positive.begin(), positive.begin() + positive.size() / 2, positive.end());
  const double median_spacing = positive[positive.size() / 2];
  scale_report.spacing = median_spacing;
  scale_report.probes = count;

  // Regions: cells holding about kScaleProbesPerRegion probes. A first size from the spacing
  // (a sample's area is about (d / 1.5)^2 for the mean k-neighbour distance d), corrected once
  // by the occupied cells it gives (a surface's cell count goes with 1 / size^2).
  field.origin = bounds.min();
  auto occupied = [&](float cell) {
    absl::flat_hash_map<std::uint64_t, std::uint32_t> cells;
    field.cell = cell;
    for (std::size_t j = 0; j < count; ++j) {
      const std::array<std::int64_t, 3> c = field.CellOf(positions[probe[j]]);
      cells.emplace(ScaleField::Key(c[0], c[1], c[2]), 0u);
    }
    return cells.size();
  };
  float cell = static_cast<float>(std::sqrt(kScaleProbesPerRegion * static_cast<double>(stride)) *
                                  median_spacing / 1.5);
  const std::size_t first_cells = occupied(cell);
  cell *= static_cast<float>(std::sqrt(kScaleProbesPerRegion * static_cast<double>(first_cells) /
                                       static_cast<double>(count)));
  field.cell = cell;
  std::vector<std::uint32_t> region_of_probe(count);
  std::vector<std::vector<std::uint32_t>> members;
  for (std::size_t j = 0; j < count; ++j) {
    const std::array<std::int64_t, 3> c = field.CellOf(positions[probe[j]]);
    const auto [it, added] = field.region_of.emplace(ScaleField::Key(c[0], c[1], c[2]),
                                                     static_cast<std::uint32_t>(members.size()));
    if (added) members.emplace_back();
    region_of_probe[j] = it->second;
    members[it->second].push_back(static_cast<std::uint32_t>(j));
  }
  const std::size_t regions = members.size();
  std::vector<double> region_spacing(regions, median_spacing);
  field.centre.assign(regions, Eigen::Vector3f::Zero());
  for (std::size_t r = 0; r < regions; ++r) {
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    std::vector<double> own;
    for (std::uint32_t j : members[r]) {
      sum += positions[probe[j]].cast<double>();
      if (spacing[j] > 0.0 && std::isfinite(spacing[j])) own.push_back(spacing[j]);
    }
    field.centre[r] = (sum / static_cast<double>(members[r].size())).cast<float>();
    if (!own.empty()) {
      std::nth_element(own.begin(), own.begin() + own.size() / 2, own.end());
      region_spacing[r] = own[own.size() / 2];
    }
  }
  // Each region's pool: itself and the occupied cells around it, weighted by the distance of
  // their centroids.
  std::vector<std::vector<std::pair<std::uint32_t, double>>> pool(regions);
  for (std::size_t r = 0; r < regions; ++r) {
    const std::array<std::int64_t, 3> c = field.CellOf(field.centre[r]);
    for (int dz = -1; dz <= 1; ++dz) {
      for (int dy = -1; dy <= 1; ++dy) {
        for (int dx = -1; dx <= 1; ++dx) {
          const auto it = field.region_of.find(ScaleField::Key(c[0] + dx, c[1] + dy, c[2] + dz));
          if (it == field.region_of.end()) continue;
          const double d2 = (field.centre[it->second] - field.centre[r]).squaredNorm();
          pool[r].push_back({it->second, std::exp(-d2 / (static_cast<double>(cell) * cell))});
        }
      }
    }
    // The cell of the centroid may differ from the region's own (a centroid near a face).
    bool has_self = false;
    for (const auto& [q, w] : pool[r]) has_self = has_self || q == r;
    if (!has_self) pool[r].push_back({static_cast<std::uint32_t>(r), 1.0});
  }

  // The leave-one-out error of each probe at the candidate levels, a level at a time.
  const double nan = std::numeric_limits<double>::quiet_NaN();
  std::vector<double> error(count * kScaleLevels, nan);
  std::vector<double> divergence(count * kScaleLevels, nan);
  std::vector<double> noise2(count, -1.0);
  std::vector<int> done(regions, 0);  // levels evaluated per region
  std::vector<double> sum(regions * kScaleLevels, 0.0);
  std::vector<double> sum_divergence(regions * kScaleLevels, 0.0);
  std::vector<double> valid(regions * kScaleLevels, 0.0);
  auto evaluate = [&](const std::vector<std::uint32_t>& which) {
    // Each listed region's probes at its next level.
    std::vector<std::uint32_t> work;
    for (std::uint32_t r : which) {
      for (std::uint32_t j : members[r]) work.push_back(j);
    }
    std::sort(work.begin(), work.end());
    ParallelFor(work.size(), 16, threads, nullptr, [&](std::size_t begin, std::size_t end) {
      for (std::size_t t = begin; t < end; ++t) {
        const std::uint32_t j = work[t];
        const std::uint32_t r = region_of_probe[j];
        const int level = done[r];
        const double h = scale_report.levels[level] * region_spacing[r];
        // The smoother's residual at the probe, and its divergence: how far the result moves
        // along the normal when the probe's sample (and the point projected) moves by delta.
        const Eigen::Vector3f& x = positions[probe[j]];
        ProbeControl control{.h = h, .tolerance = kProbeTolerance};
        ProbeFit fit;
        const MlsProjection p = ProjectWith(x, std::nullopt, &control, &fit);
        if (p.outcome == MlsOutcome::kUnchanged || !std::isfinite(fit.residual)) continue;
        const double delta = kDivergenceStep * h;
        const Eigen::Vector3f moved = x + static_cast<float>(delta) * p.normal;
        ProbeControl shifted{.h = h,
                             .tolerance = kProbeTolerance,
                             .sample = static_cast<std::int64_t>(probe[j]),
                             .sample_at = moved};
        const MlsProjection q = ProjectWith(moved, std::nullopt, &shifted, nullptr);
        const double d =
            q.outcome == MlsOutcome::kUnchanged
                ? 1.0
                : (q.position - p.position).cast<double>().dot(p.normal.cast<double>()) / delta;
        // The residual across the fitted surface (along its normal at the result; the height
        // along the reference plane's normal grows with the slope of the fit over it).
        const double residual = (x - p.position).cast<double>().dot(p.normal.cast<double>());
        error[j * kScaleLevels + level] = residual * residual;
        divergence[j * kScaleLevels + level] = std::isfinite(d) ? d : 1.0;
        if (level == 0) noise2[j] = fit.noise2;
      }
    });
    scale_report.projections += work.size();
    for (std::uint32_t r : which) {
      const int level = done[r];
      for (std::uint32_t j : members[r]) {
        const double e = error[j * kScaleLevels + level];
        if (std::isnan(e)) continue;
        sum[r * kScaleLevels + level] += e;
        sum_divergence[r * kScaleLevels + level] += divergence[j * kScaleLevels + level];
        valid[r * kScaleLevels + level] += 1.0;
      }
      ++done[r];
    }
  };
  std::vector<std::uint32_t> all(regions);
  std::iota(all.begin(), all.end(), 0u);
  for (int level = 0; level < kInitialScaleLevels; ++level) evaluate(all);
  // The pooled error of region r at each level its whole pool has: (levels, values).
  auto pooled = [&](std::size_t r, std::vector<double>* out) {
    int complete = kScaleLevels;
    for (const auto& [q, w] : pool[r]) complete = std::min(complete, done[q]);
    out->assign(complete, nan);
    // Generalised cross-validation: the mean squared residual over (1 - mean divergence)^2
    // estimates the noise variance plus the smoother's mean squared error.
    for (int j = 0; j < complete; ++j) {
      double s = 0.0, d = 0.0, c = 0.0;
      for (const auto& [q, w] : pool[r]) {
        s += w * sum[q * kScaleLevels + j];
        d += w * sum_divergence[q * kScaleLevels + j];
        c += w * valid[q * kScaleLevels + j];
      }
      if (!(c > 0.0)) continue;
      const double free = 1.0 - std::clamp(d / c, 0.0, kMaxDivergence);
      (*out)[j] = s / c / (free * free);
    }
  };
  auto least = [](const std::vector<double>& v) {
    int best = -1;
    for (int j = 0; j < static_cast<int>(v.size()); ++j) {
      if (!std::isnan(v[j]) && (best < 0 || v[j] < v[best])) best = j;
    }
    return best;
  };
  // Further levels where a region's pooled error still falls at its largest level: that
  // region and its pool evaluate their next level.
  std::vector<double> values;
  for (int round = 0; round < 4 * kScaleLevels; ++round) {
    std::vector<char> next(regions, 0);
    bool any = false;
    for (std::size_t r = 0; r < regions; ++r) {
      pooled(r, &values);
      const int best = least(values);
      const int top = static_cast<int>(values.size()) - 1;
      if (best < 0 || best != top || top + 1 >= kScaleLevels) continue;
      for (const auto& [q, w] : pool[r]) {
        if (done[q] <= top + 1 && done[q] < kScaleLevels) next[q] = 1;
      }
      any = true;
    }
    if (!any) break;
    std::vector<std::uint32_t> which;
    for (std::size_t r = 0; r < regions; ++r) {
      if (next[r]) which.push_back(static_cast<std::uint32_t>(r));
    }
    if (which.empty()) break;
    evaluate(which);
  }

  // The choice per region: the least pooled error, refined by the parabola through it and its
  // two neighbouring levels (in log h, where the levels are evenly spaced).
  field.log_h.assign(regions, 0.0f);
  std::vector<double> region_noise;
  std::vector<double> share(kScaleLevels, 0.0);
  for (std::size_t r = 0; r < regions; ++r) {
    pooled(r, &values);
    const int best = least(values);
    double level = best < 0 ? 3.0 : static_cast<double>(best);
    if (best > 0 && best + 1 < static_cast<int>(values.size()) && !std::isnan(values[best - 1]) &&
        !std::isnan(values[best + 1])) {
      const double lo = values[best - 1], mid = values[best], hi = values[best + 1];
      const double curvature = lo - 2.0 * mid + hi;
      if (curvature > 0.0) level += std::clamp(0.5 * (lo - hi) / curvature, -0.5, 0.5);
    }
    // In steps of 1/16 level (2 % of h): the errors' last bits, which follow the samples'
    // storage order, do not reach h.
    level = std::round(level * 16.0) / 16.0;
    const double h = kFirstScale * std::pow(kScaleStep, level) * region_spacing[r];
    field.log_h[r] = static_cast<float>(std::log(h));
    share[static_cast<std::size_t>(std::clamp(std::lround(level), 0L, kScaleLevels - 1L))] += 1.0;
    std::vector<double> own;
    for (std::uint32_t j : members[r]) {
      if (noise2[j] >= 0.0) own.push_back(noise2[j]);
    }
    if (!own.empty()) {
      std::nth_element(own.begin(), own.begin() + own.size() / 2, own.end());
      region_noise.push_back(std::sqrt(own[own.size() / 2]));
    }
  }
  std::vector<float> sorted = field.log_h;
  std::sort(sorted.begin(), sorted.end());
  field.fallback_log_h = sorted[sorted.size() / 2];
  scale_report.regions = regions;
  scale_report.region_size = cell;
  scale_report.h_min = std::exp(static_cast<double>(sorted.front()));
  scale_report.h_median = std::exp(static_cast<double>(field.fallback_log_h));
  scale_report.h_max = std::exp(static_cast<double>(sorted.back()));
  for (double& v : share) v /= static_cast<double>(regions);
  scale_report.share = share;
  if (!region_noise.empty()) {
    std::nth_element(region_noise.begin(), region_noise.begin() + region_noise.size() / 2,
                     region_noise.end());
    scale_report.noise = region_noise[region_noise.size() / 2];
  }
}
std::size_t MlsSurface::size() const { return impl_->positions.size(); }
const KdIndex& MlsSurface::index() const {
  Impl& impl = *impl_;
  std::call_once(impl.index_once, [&impl] {
    if (impl.slots.empty()) return;
    // The surface's own copy of the samples under their slots (the spans have one length).
    if (!impl.slot_index.Build(impl.positions, impl.slots).ok()) impl.slot_index.Clear();
  });
  return impl.slot_index;
}

std::vector<std::uint32_t> MlsSurface::SpatialOrder(std::span<const Eigen::Vector3f> xs,
                                                    int threads) const {
  const Impl& impl = *impl_;
  // A stable radix sort by the index of the point's grid cell in the dense numbering of the
  // grid's bounds (key order); points off the bounds, non-finite ones, and all points of a
  // grid too wide for a dense numbering keep their input order after them. Linear in the
  // points; any order gives the same projections.
  const std::size_t n = xs.size();
  constexpr std::uint64_t kLast = 0xffffffffu;
  std::vector<std::uint64_t> keys(n);
  ParallelFor(n, 1 << 14, n < kParallelBuild ? 1 : threads, nullptr,
              [&](std::size_t begin, std::size_t end) {
                for (std::size_t i = begin; i < end; ++i) {
                  const Eigen::Vector3f& x = xs[i];
                  // Not contained: off the bounds or not finite.
                  const std::uint64_t key =
                      impl.dense_cells && impl.bounds.contains(x)
                          ? impl.DenseIndex(impl.CellCoord(x.x(), 0), impl.CellCoord(x.y(), 1),
                                            impl.CellCoord(x.z(), 2))
                          : kLast;
                  keys[i] = key << 32 | i;
                }
              });
  SortByHighWord(&keys);
  std::vector<std::uint32_t> order(n);
  for (std::size_t t = 0; t < n; ++t) order[t] = static_cast<std::uint32_t>(keys[t] & kLast);
  return order;
}

float MlsSurface::Impl::BlockFor(const Eigen::Vector3f& x, Scratch* scratch) const {
  Block& block = scratch->block;
  const std::int64_t c[3] = {CellCoord(x.x(), 0), CellCoord(x.y(), 1), CellCoord(x.z(), 2)};
  const std::uint64_t key = KeyOf(c[0], c[1], c[2]);
  if (block.surface_id != id || block.key != key) {
    // Within a row of cells (fixed y and z) the keys ascend with x, so the block's cells of
    // one row are a run of the key-ordered cells and their samples one run of the storage.
    // The run is found from the row's cursor when x advances along the same rows (the usual
    // case in SpatialOrder), else by binary search.
    const bool same_rows =
        block.surface_id == id && (block.key >> kKeyBits) == (key >> kKeyBits) && key > block.key;
    block.surface_id = id;
    block.key = key;
    block.index.clear();
    block.px.clear();
    block.py.clear();
    block.pz.clear();
    const std::uint32_t cells = static_cast<std::uint32_t>(cell_keys.size());
    const std::int64_t x_lo = std::max<std::int64_t>(c[0] - 1, 0);
    const std::int64_t x_hi = std::min<std::int64_t>(c[0] + 1, kMaxCoord);
    for (int dz = -1; dz <= 1; ++dz) {
      for (int dy = -1; dy <= 1; ++dy) {
        const std::int64_t iz = c[2] + dz;
        const std::int64_t iy = c[1] + dy;
        if (std::min(iy, iz) < 0 || std::max(iy, iz) > kMaxCoord) continue;
        const std::uint64_t first = KeyOf(x_lo, iy, iz);
        const std::uint64_t last = KeyOf(x_hi, iy, iz);
        std::uint32_t& cursor = block.row_cursor[3 * (dz + 1) + dy + 1];
        std::uint32_t at = 0;
        if (same_rows && cursor <= cells && (cursor == 0 || cell_keys[cursor - 1] < first)) {
          at = cursor;
          for (int step = 0; at < cells && cell_keys[at] < first; ++step, ++at) {
            if (step == 8) {
              at = static_cast<std::uint32_t>(
                  std::lower_bound(cell_keys.begin() + at, cell_keys.end(), first) -
                  cell_keys.begin());
              break;
            }
          }
        } else {
          at = static_cast<std::uint32_t>(
              std::lower_bound(cell_keys.begin(), cell_keys.end(), first) - cell_keys.begin());
        }
        cursor = at;
        std::uint32_t end = at;
        while (end < cells && cell_keys[end] <= last) ++end;
        if (end == at) continue;
        const std::uint32_t begin_sample = cell_begin[at];
        const std::uint32_t end_sample = cell_begin[end];
        const std::size_t size = block.index.size();
        const std::size_t count = end_sample - begin_sample;
        block.index.resize(size + count);
        std::iota(block.index.begin() + static_cast<std::ptrdiff_t>(size), block.index.end(),
                  begin_sample);
        block.px.insert(block.px.end(), xs.begin() + begin_sample, xs.begin() + end_sample);
        block.py.insert(block.py.end(), ys.begin() + begin_sample, ys.begin() + end_sample);
        block.pz.insert(block.pz.end(), zs.begin() + begin_sample, zs.begin() + end_sample);
      }
    }
    for (int a = 0; a < 3; ++a) {
      block.lo[a] = grid_origin[a] + static_cast<float>(c[a] - 1) * cell_size;
      block.hi[a] = grid_origin[a] + static_cast<float>(c[a] + 2) * cell_size;
    }
  }
  // A query clamped into the grid (outside it) lies outside the box: no guaranteed ball. The
  // cell bounds are shrunk by 1 % of a cell against the rounding of the cell coordinates.
  const float slack = 0.01f * cell_size;
  return std::min((x - block.lo).minCoeff(), (block.hi - x).minCoeff()) - slack;
}

double MlsSurface::Impl::MeanKnnDistance(const Eigen::Vector3f& x, float covered, Scratch* scratch,
                                         float* kth, bool prefiltered) const {
  const std::size_t k = static_cast<std::size_t>(options.k);
  Buffer<float>& knn = scratch->knn;
  if (!prefiltered) knn.clear();
  // The samples of the block within a radius r <= covered: every sample within r of x, so the
  // k nearest when there are at least k. First the usual reach, then the whole ball.
  auto from_block = [&](float r) {
    const Block& block = scratch->block;
    const float r2 = r * r;
    const std::size_t n = block.d2.size();
    knn.resize(n);
    std::size_t kept = 0;
    for (std::size_t i = 0; i < n; ++i) {
      knn[kept] = block.d2[i];
      kept += block.d2[i] <= r2 ? 1 : 0;
    }
    knn.resize(kept);
  };
  if (covered > 0.0f) {
    if (!prefiltered && knn_reach > 0.0f && knn_reach < covered) from_block(knn_reach);
    if (knn.size() < k) from_block(covered);
  }
  if (knn.size() < k) {
    // Widening gathers until the ball holds k samples or every sample.
    const float reach = (x - bounds.center()).norm() + 0.5f * bounds.diagonal().norm();
    float radius = std::max(covered, cell_size);
    for (;;) {
      Gather(x, radius, scratch);
      if (scratch->size() >= k || radius >= reach) break;
      radius *= 2.0f;
    }
    knn.clear();
    for (std::size_t i = 0; i < scratch->size(); ++i) {
      knn.push_back(Dist2(scratch->gx[i], scratch->gy[i], scratch->gz[i]));
    }
  }
  if (knn.empty()) return 0.0;
  const std::size_t m = std::min(k, knn.size());
  // The m smallest, ascending (the same values whichever way they are found).
  const float* nearest = knn.data();
#if defined(__x86_64__)
  if (kWideLanes && knn.size() <= kRankMax) {
    const std::size_t n = knn.size();
    knn.resize(n + m);
    float* ranked = knn.data() + n;
    SmallestSorted8(knn.data(), n, m, ranked);
    nearest = ranked;
  } else
#endif
  {
    if (m < knn.size()) {
      std::nth_element(knn.begin(), knn.begin() + static_cast<std::ptrdiff_t>(m - 1), knn.end());
    }
    std::sort(knn.begin(), knn.begin() + static_cast<std::ptrdiff_t>(m));
  }
  double sum = 0.0;
  for (std::size_t i = 0; i < m; ++i) sum += std::sqrt(static_cast<double>(nearest[i]));
  if (kth != nullptr) *kth = std::sqrt(nearest[m - 1]);
  return sum / static_cast<double>(m);
}

MlsProjection MlsSurface::Project(const Eigen::Vector3f& x,
                                  const std::optional<Eigen::Vector3f>& hint) const {
  return impl_->Project(x, hint);
}

namespace {

// The unit eigenvector of the smallest eigenvalue of the symmetric positive semi-definite
// `a` (largest entry 1 in magnitude, so its largest eigenvalue lies in [1, 3]), without the
// trigonometry of the closed-form solver: the smallest root l0 of the characteristic
// polynomial by Newton's method from 0 (on [0, l0] the polynomial is decreasing and convex,
// so the steps rise monotonically to l0, quadratically near it), then the longest cross
// product of two rows of a - l0 I. False (no answer) when the two smallest eigenvalues lie
// within kEigenGap of each other (the vector is ill-determined, or the neighbourhood is
// collinear or coincident) or Newton does not settle: the caller then asks the general
// solver, which decides those cases.
//
// `guess` (in a's units; <= 0: none) starts Newton nearer to l0, as the previous plane of
// the same projection does: from where the polynomial is still convex and decreasing (left
// of its inflection c2 / 3), a step from the right of l0 lands left of it, and the steps rise
// to l0 from there; elsewhere Newton starts from 0. `*root` receives l0.
//
// A fast path in front of the shared analysis (PlaneOfScaledCovariance, which decides every
// case this declines), not a second copy of it: the outlier classifier's row fit has its own
// fast path (Halley's method, in SIMD lanes, row_fit.h) because each is tuned to its caller's
// warm start and layout, and either changing would change the bits of its results.
bool SmallestEigenvector(const Eigen::Matrix3d& a, double guess, Eigen::Vector3d* out,
                         double* root) {
  constexpr double kEigenGap = 1e-3;
  constexpr int kMaxNewtonSteps = 32;
  const double a00 = a(0, 0), a01 = a(0, 1), a02 = a(0, 2);
  const double a11 = a(1, 1), a12 = a(1, 2), a22 = a(2, 2);
  // det(a - l I) = -l^3 + c2 l^2 - c1 l + c0.
  const double c2 = a00 + a11 + a22;
  const double c1 = (a00 * a11 - a01 * a01) + (a00 * a22 - a02 * a02) + (a11 * a22 - a12 * a12);
  const double c0 =
      a00 * (a11 * a22 - a12 * a12) - a01 * (a01 * a22 - a12 * a02) + a02 * (a01 * a12 - a11 * a02);
  if (!(c0 >= 0.0) || !(c1 > 0.0) || !std::isfinite(c0 + c1 + c2)) return false;
  double l = 0.0;
  if (guess > 0.0 && guess < c2 / 3.0 && (-3.0 * guess + 2.0 * c2) * guess - c1 < 0.0) {
    l = guess;
  }
  bool settled = false;
  // Two steps without a data-dependent exit (from the previous plane's root they usually
  // settle), then steps until one is below 1e-6.
  for (int step = 0; step < 2; ++step) {
    const double p = ((-l + c2) * l - c1) * l + c0;
    const double dp = (-3.0 * l + 2.0 * c2) * l - c1;  // < 0 below l0
    l += dp < 0.0 ? -p / dp : 0.0;
  }
  for (int step = 2; step < kMaxNewtonSteps; ++step) {
    const double p = ((-l + c2) * l - c1) * l + c0;
    const double dp = (-3.0 * l + 2.0 * c2) * l - c1;  // < 0 below l0
    if (!(dp < 0.0)) break;
    const double delta = -p / dp;
    if (!(std::abs(delta) > 1e-6)) {  // the remaining error is about delta^2 / l1: negligible
      settled = true;
      break;
    }
    l += delta;
  }
  if (!settled) return false;
  *root = l;
  // The other two eigenvalues: the roots of l^2 - (c2 - l0) l + c1 - l0 (c2 - l0).
  const double sum = c2 - l;
  const double product = c1 - l * sum;
  const double discriminant = sum * sum - 4.0 * product;
  const double l1 = 0.5 * (sum - std::sqrt(std::max(0.0, discriminant)));
  if (!(l1 - l > kEigenGap)) return false;
  const Eigen::Vector3d r0(a00 - l, a01, a02);
  const Eigen::Vector3d r1(a01, a11 - l, a12);
  const Eigen::Vector3d r2(a02, a12, a22 - l);
  const Eigen::Vector3d x01 = r0.cross(r1);
  const Eigen::Vector3d x02 = r0.cross(r2);
  const Eigen::Vector3d x12 = r1.cross(r2);
  const double n01 = x01.squaredNorm(), n02 = x02.squaredNorm(), n12 = x12.squaredNorm();
  const Eigen::Vector3d& best = n01 >= n02 ? (n01 >= n12 ? x01 : x12) : (n02 >= n12 ? x02 : x12);
  const double length2 = std::max({n01, n02, n12});
  if (!(length2 > 0.0) || !std::isfinite(length2)) return false;
  *out = best / std::sqrt(length2);
  return true;
}

// The weighted moments of one reference-plane pass: sums of w, w d and w d d^T over the
// gathered samples, d the offset from x_r.
struct PlaneMoments {
  float w = 0.0f;
  float x = 0.0f, y = 0.0f, z = 0.0f;
  float xx = 0.0f, xy = 0.0f, xz = 0.0f, yy = 0.0f, yz = 0.0f, zz = 0.0f;
  int samples = 0;  // within the cutoff
};

// WeighPass over vectors V.
template <typename V, typename M = typename MaskOf<V>::type>
[[gnu::always_inline]] inline PlaneMoments WeighPassOf(const Eigen::Vector3f& o, float cutoff2,
                                                       float neg_inv_h2, Scratch* scratch) {
  constexpr std::size_t kStep = kLanesOf<V>;
  const std::size_t n = scratch->padded();
  scratch->w.resize(n);
  const float* gx = scratch->gx.data();
  const float* gy = scratch->gy.data();
  const float* gz = scratch->gz.data();
  float* wp = scratch->w.data();
  const V ox = Splat<V>(o.x()), oy = Splat<V>(o.y()), oz = Splat<V>(o.z());
  const V c2 = Splat<V>(cutoff2), scale = Splat<V>(neg_inv_h2);
  V sw{}, sx{}, sy{}, sz{}, sxx{}, sxy{}, sxz{}, syy{}, syz{}, szz{};
  M count{};
  for (std::size_t i = 0; i < n; i += kStep) {
    const V dx = Load<V>(gx + i) - ox;
    const V dy = Load<V>(gy + i) - oy;
    const V dz = Load<V>(gz + i) - oz;
    const V d2 = MulAdd(dz, dz, MulAdd(dy, dy, dx * dx));
    const M inside = d2 <= c2;
    const V w = Select(inside, ExpNonPositive(d2 * scale));
    count -= inside;
    Store(wp + i, w);
    const V wx = w * dx, wy = w * dy, wz = w * dz;
    sw += w;
    sx += wx;
    sy += wy;
    sz += wz;
    sxx = MulAdd(wx, dx, sxx);
    sxy = MulAdd(wx, dy, sxy);
    sxz = MulAdd(wx, dz, sxz);
    syy = MulAdd(wy, dy, syy);
    syz = MulAdd(wy, dz, syz);
    szz = MulAdd(wz, dz, szz);
  }
  PlaneMoments m;
  m.w = Sum(sw);
  m.x = Sum(sx);
  m.y = Sum(sy);
  m.z = Sum(sz);
  m.xx = Sum(sxx);
  m.xy = Sum(sxy);
  m.xz = Sum(sxz);
  m.yy = Sum(syy);
  m.yz = Sum(syz);
  m.zz = Sum(szz);
  m.samples = 0;
  for (std::size_t lane = 0; lane < kStep; ++lane) m.samples += count[lane];
  return m;
}

// The moments of the degree-2 fit in one fused pass: with (u, v) = (d . eu, d . ev) / h - (u0,
// v0) and f = d . n - f0 for the offset d of each sample from the weight centre (offset `o`
// from the gather centre), sums of w u^a v^b (a + b <= 4, in `uv`, order 1, u, v, uu, uv, vv,
// uuu, uuv, uvv, vvv, u4, u3v, u2v2, uv3, v4) and of w f u^a v^b (a + b <= 2, in `fuv`, order
// 1, u, v, uu, uv, vv). With kSpread also sum w^2 and sum w f^2 (in `spread`), from which the
// shrunk fit estimates the noise and the variance of the fitted height.
template <typename V, bool kSpread>
[[gnu::always_inline]] inline void PolynomialPassOf(const Eigen::Vector3f& o,
                                                    const Eigen::Vector3f& euh,
                                                    const Eigen::Vector3f& evh,
                                                    const Eigen::Vector3f& nf, float u0, float v0,
                                                    float f0, const Scratch& scratch, double uv[15],
                                                    double fuv[6], double spread[2]) {
  constexpr std::size_t kStep = kLanesOf<V>;
  const std::size_t n = scratch.padded();
  const float* gx = scratch.gx.data();
  const float* gy = scratch.gy.data();
  const float* gz = scratch.gz.data();
  const float* wp = scratch.w.data();
  const V ox = Splat<V>(o.x()), oy = Splat<V>(o.y()), oz = Splat<V>(o.z());
  V s[15] = {};
  V t[6] = {};
  V ww = {}, wff = {};
  for (std::size_t i = 0; i < n; i += kStep) {
    const V dx = Load<V>(gx + i) - ox;
    const V dy = Load<V>(gy + i) - oy;
    const V dz = Load<V>(gz + i) - oz;
    const V w = Load<V>(wp + i);
    const V u = MulAdd(dz, Splat<V>(euh.z()),
                       MulAdd(dy, Splat<V>(euh.y()), MulAdd(dx, Splat<V>(euh.x()), Splat<V>(-u0))));
    const V v = MulAdd(dz, Splat<V>(evh.z()),
                       MulAdd(dy, Splat<V>(evh.y()), MulAdd(dx, Splat<V>(evh.x()), Splat<V>(-v0))));
    const V f = MulAdd(dz, Splat<V>(nf.z()),
                       MulAdd(dy, Splat<V>(nf.y()), MulAdd(dx, Splat<V>(nf.x()), Splat<V>(-f0))));
    const V wu = w * u, wv = w * v;
    const V wuu = wu * u, wuv = wu * v, wvv = wv * v;
    const V uu = u * u, uv2 = u * v, vv = v * v;
    s[0] += w;
    s[1] += wu;
    s[2] += wv;
    s[3] += wuu;
    s[4] += wuv;
    s[5] += wvv;
    s[6] = MulAdd(wuu, u, s[6]);
    s[7] = MulAdd(wuu, v, s[7]);
    s[8] = MulAdd(wuv, v, s[8]);
    s[9] = MulAdd(wvv, v, s[9]);
    s[10] = MulAdd(wuu, uu, s[10]);
    s[11] = MulAdd(wuu, uv2, s[11]);
    s[12] = MulAdd(wuu, vv, s[12]);
    s[13] = MulAdd(wuv, vv, s[13]);
    s[14] = MulAdd(wvv, vv, s[14]);
    t[0] = MulAdd(w, f, t[0]);
    t[1] = MulAdd(wu, f, t[1]);
    t[2] = MulAdd(wv, f, t[2]);
    t[3] = MulAdd(wuu, f, t[3]);
    t[4] = MulAdd(wuv, f, t[4]);
    t[5] = MulAdd(wvv, f, t[5]);
    if constexpr (kSpread) {
      ww = MulAdd(w, w, ww);
      wff = MulAdd(w * f, f, wff);
    }
  }
  for (int j = 0; j < 15; ++j) uv[j] = Sum(s[j]);
  for (int j = 0; j < 6; ++j) fuv[j] = Sum(t[j]);
  if constexpr (kSpread) {
    spread[0] = Sum(ww);
    spread[1] = Sum(wff);
  }
}

// The attributes of the eight-lane passes: AVX2 with FMA, and MulAdd contracted. GCC
// contracts only with -ffp-contract=fast, which ISO C++ mode turns off; Clang contracts within
// an expression by default (and has no optimize attribute).
#if defined(__clang__)
#define SCANCLEAN_WIDE_PASS gnu::target("avx2,fma")
#define SCANCLEAN_WIDEST_PASS gnu::target("avx512f,avx512dq,avx2,fma")
#else
#define SCANCLEAN_WIDE_PASS gnu::target("avx2,fma"), gnu::optimize("fp-contract=fast")
#define SCANCLEAN_WIDEST_PASS \
  gnu::target("avx512f,avx512dq,avx2,fma"), gnu::optimize("fp-contract=fast")
#endif
[[SCANCLEAN_WIDEST_PASS]] PlaneMoments WeighPass16(const Eigen::Vector3f& o, float cutoff2,
                                                   float neg_inv_h2, Scratch* scratch) {
  return WeighPassOf<F16>(o, cutoff2, neg_inv_h2, scratch);
}
template <bool kSpread>
[[SCANCLEAN_WIDEST_PASS]] void PolynomialPass16(const Eigen::Vector3f& o,
                                                const Eigen::Vector3f& euh,
                                                const Eigen::Vector3f& evh,
                                                const Eigen::Vector3f& nf, float u0, float v0,
                                                float f0, const Scratch& scratch, double uv[15],
                                                double fuv[6], double spread[2]) {
  PolynomialPassOf<F16, kSpread>(o, euh, evh, nf, u0, v0, f0, scratch, uv, fuv, spread);
}
[[SCANCLEAN_WIDE_PASS]] PlaneMoments WeighPass8(const Eigen::Vector3f& o, float cutoff2,
                                                float neg_inv_h2, Scratch* scratch) {
  return WeighPassOf<F8>(o, cutoff2, neg_inv_h2, scratch);
}
PlaneMoments WeighPass4(const Eigen::Vector3f& o, float cutoff2, float neg_inv_h2,
                        Scratch* scratch) {
  return WeighPassOf<F4>(o, cutoff2, neg_inv_h2, scratch);
}
template <bool kSpread>
[[SCANCLEAN_WIDE_PASS]] void PolynomialPass8(const Eigen::Vector3f& o, const Eigen::Vector3f& euh,
                                             const Eigen::Vector3f& evh, const Eigen::Vector3f& nf,
                                             float u0, float v0, float f0, const Scratch& scratch,
                                             double uv[15], double fuv[6], double spread[2]) {
  PolynomialPassOf<F8, kSpread>(o, euh, evh, nf, u0, v0, f0, scratch, uv, fuv, spread);
}
template <bool kSpread>
void PolynomialPass4(const Eigen::Vector3f& o, const Eigen::Vector3f& euh,
                     const Eigen::Vector3f& evh, const Eigen::Vector3f& nf, float u0, float v0,
                     float f0, const Scratch& scratch, double uv[15], double fuv[6],
                     double spread[2]) {
  PolynomialPassOf<F4, kSpread>(o, euh, evh, nf, u0, v0, f0, scratch, uv, fuv, spread);
}
#undef SCANCLEAN_WIDE_PASS
#undef SCANCLEAN_WIDEST_PASS

// One fused pass over the gathered samples for weights centred at x_r (offset `o` from the
// gather centre): scratch w receives the Gaussian weights (0 beyond the cutoff and for pads),
// the result the moments of the reference plane.
PlaneMoments WeighPass(const Eigen::Vector3f& o, float cutoff2, float neg_inv_h2,
                       Scratch* scratch) {
  if (kWidestLanes) return WeighPass16(o, cutoff2, neg_inv_h2, scratch);
  return kWideLanes ? WeighPass8(o, cutoff2, neg_inv_h2, scratch)
                    : WeighPass4(o, cutoff2, neg_inv_h2, scratch);
}

// The moments of the degree-2 fit (see PolynomialPassOf).
template <bool kSpread>
void PolynomialPass(const Eigen::Vector3f& o, const Eigen::Vector3f& euh,
                    const Eigen::Vector3f& evh, const Eigen::Vector3f& nf, float u0, float v0,
                    float f0, const Scratch& scratch, double uv[15], double fuv[6],
                    double spread[2]) {
  if (kWidestLanes) {
    PolynomialPass16<kSpread>(o, euh, evh, nf, u0, v0, f0, scratch, uv, fuv, spread);
  } else if (kWideLanes) {
    PolynomialPass8<kSpread>(o, euh, evh, nf, u0, v0, f0, scratch, uv, fuv, spread);
  } else {
    PolynomialPass4<kSpread>(o, euh, evh, nf, u0, v0, f0, scratch, uv, fuv, spread);
  }
}

}  // namespace

namespace {

// The degree-1 fit nested in the degree-2 one (same weights, same frame): its coefficients of
// 1, u, v, and (a^-1)_00 - (a_3^-1)_00 for the 6x6 normal matrix a and its leading 3x3 block
// a_3, the variance of the fitted height g(0, 0) that the three quadratic terms add, per
// unit of noise variance.
struct NestedPlane {
  double x[3];
  double extra_variance;
  double plane_variance;  // (a_3^-1)_00: the plane's, per unit of noise variance
};

// Solves the 6x6 normal equations a x = b (a symmetric; only its lower triangle is read) by
// an LDL^T factorisation without pivoting (a is positive semi-definite: a weighted Gram
// matrix). False when the fit is ill-conditioned: a pivot not above kPivotRatio times the
// largest, or a result that is not finite. With `plane`, also the fit over the leading three
// terms (1, u, v), whose factors are the leading part of the same factorisation.
bool SolveNormalEquations(const double (&a)[6][6], const double (&b)[6], double (&x)[6],
                          NestedPlane* plane = nullptr) {
  constexpr int n = 6;
  double l[n][n] = {};
  double d[n];
  double largest = 0.0;
  for (int j = 0; j < n; ++j) {
    double dj = a[j][j];
    for (int k = 0; k < j; ++k) dj -= l[j][k] * l[j][k] * d[k];
    if (!(dj > kPivotRatio * largest)) return false;  // also a NaN
    largest = std::max(largest, dj);
    d[j] = dj;
    const double inv = 1.0 / dj;
    for (int i = j + 1; i < n; ++i) {
      double v = a[i][j];
      for (int k = 0; k < j; ++k) v -= l[i][k] * l[j][k] * d[k];
      l[i][j] = v * inv;
    }
  }
  for (int j = 0; j < n; ++j) {
    if (!(d[j] > kPivotRatio * largest)) return false;
  }
  double y[n];
  for (int i = 0; i < n; ++i) {
    double v = b[i];
    for (int k = 0; k < i; ++k) v -= l[i][k] * y[k];
    y[i] = v;
  }
  for (int i = n - 1; i >= 0; --i) {
    double v = y[i] / d[i];
    for (int k = i + 1; k < n; ++k) v -= l[k][i] * x[k];
    x[i] = v;
  }
  for (int i = 0; i < n; ++i) {
    if (!std::isfinite(x[i])) return false;
  }
  if (plane != nullptr) {
    for (int i = 2; i >= 0; --i) {
      double v = y[i] / d[i];
      for (int k = i + 1; k < 3; ++k) v -= l[k][i] * plane->x[k];
      plane->x[i] = v;
    }
    // z = L^-1 e0; (a^-1)_00 = sum z_i^2 / d_i, and the leading 3x3 block's is the same sum
    // over i < 3.
    double z[n];
    plane->extra_variance = 0.0;
    plane->plane_variance = 0.0;
    for (int i = 0; i < n; ++i) {
      double v = i == 0 ? 1.0 : 0.0;
      for (int k = 0; k < i; ++k) v -= l[i][k] * z[k];
      z[i] = v;
      (i >= 3 ? plane->extra_variance : plane->plane_variance) += v * v / d[i];
    }
  }
  return true;
}

// The shrunk fit (MlsOptions::shrink): the heights g1 (degree 1) and g2 (degree 2) at the
// origin blended as g1 - mu (g1 - g2), mu = max(0, 1 - V / (g1 - g2)^2), V the variance of
// g1 - g2 under the noise alone, and the linear coefficients likewise. For nested least-squares
// fits g1 - g2 has mean b (g1's curvature bias) and variance V, and is uncorrelated with g1, so
// the mean squared error of the blend is (1 - mu)^2 b^2 + var(g1) + mu^2 V, least at
// mu = b^2 / (b^2 + V); (g1 - g2)^2 - V estimates b^2. The noise variance comes from the
// residual of the degree-2 fit, sum w r^2 = sum w f^2 - coeff . fmom, over its effective
// degrees of freedom sum w - 6 sum w^2 / sum w; the weights scale the variances by
// sum w^2 / sum w (exact for equal weights). Leaves coeff alone when the estimate is undefined.
// Returns mu (1 when coeff was left alone).
// The noise variance estimate of the degree-2 fit: its weighted residual over its effective
// degrees of freedom (< 0 when undefined).
double FitNoiseVariance(double total, const double (&spread)[2], const double (&fmom)[6],
                        const double (&coeff)[6]) {
  if (!(total > 0.0)) return -1.0;
  const double dof = total - 6.0 * spread[0] / total;
  if (!(dof > 0.0)) return -1.0;
  double rss = spread[1];
  for (int i = 0; i < 6; ++i) rss -= coeff[i] * fmom[i];
  return std::max(0.0, rss) / dof;
}

double ShrinkTowardsPlane(double total, const double (&spread)[2], const double (&fmom)[6],
                          const NestedPlane& plane, double (&coeff)[6]) {
  const double noise = FitNoiseVariance(total, spread, fmom, coeff);
  if (!(noise >= 0.0)) return 1.0;
  const double ratio = spread[0] / total;
  const double v = noise * ratio * std::max(0.0, plane.extra_variance);
  const double gap = plane.x[0] - coeff[0];
  const double gap2 = gap * gap;
  const double mu = gap2 > v ? 1.0 - v / gap2 : 0.0;
  if (!std::isfinite(mu)) return 1.0;
  for (int i = 0; i < 3; ++i) coeff[i] = plane.x[i] + mu * (coeff[i] - plane.x[i]);
  return mu;
}

// Whether the reference-plane iteration is in a cycle of period 2 at `iteration`: the weights
// of this plane and of the one before were centred within `tolerance` of those two planes
// earlier (`centred_at`, slot iteration % kCycleMemory).
bool InTwoCycle(const std::array<Eigen::Vector3d, kCycleMemory>& centred_at, int iteration,
                double tolerance) {
  if (iteration < kCycleMemory) return false;
  for (int back = 0; back < 2; ++back) {
    const Eigen::Vector3d& now = centred_at[(iteration - back) % kCycleMemory];
    const Eigen::Vector3d& before = centred_at[(iteration - back - 2) % kCycleMemory];
    if (!((now - before).norm() < tolerance)) return false;
  }
  return true;
}

}  // namespace

MlsProjection MlsSurface::Impl::ProjectWith(const Eigen::Vector3f& x,
                                            const std::optional<Eigen::Vector3f>& hint,
                                            const ProbeControl* probe, ProbeFit* fit) const {
  const double h_fixed = probe != nullptr ? probe->h : 0.0;
  const double tolerance_h = probe != nullptr ? probe->tolerance : options.tolerance;
  const std::int64_t moved_sample = probe != nullptr ? probe->sample : -1;
  MlsProjection result;
  result.position = x;
  Eigen::Vector3f hint_unit = Eigen::Vector3f::Zero();
  if (hint.has_value() && hint->allFinite() && hint->squaredNorm() > 0.0f) {
    hint_unit = hint->normalized();
  }
  result.normal = hint_unit;
  if (!x.allFinite() || positions.empty()) return result;

  Scratch& scratch = ThreadScratch();

  // The candidate block of x's cell; with an adaptive h, the squared distances of its samples
  // to x (the k-NN scale and the first gather use them).
  const float covered = BlockFor(x, &scratch);
  // With an adaptive h the same pass keeps the distances within the usual k-th neighbour
  // reach for MeanKnnDistance.
  const bool from_field = !(h_fixed > 0.0) && FieldScale();
  const bool adaptive = !(h_fixed > 0.0) && !(options.h > 0.0) && !from_field;
  const bool prefilter = adaptive && covered > 0.0f && knn_reach > 0.0f && knn_reach < covered;
  {
    Block& block = scratch.block;
    const std::size_t n = block.index.size();
    if (adaptive) block.d2.resize(n);
    if (prefilter) {
      Buffer<float>& knn = scratch.knn;
      knn.resize(n + kLanes);
      const float r2 = knn_reach * knn_reach;
      std::size_t kept = 0;
#if defined(__x86_64__)
      if (kWideLanes) {
        kept = DistancePass8(block, n, x, r2, block.d2.data(), knn.data());
      } else
#endif
      {
        for (std::size_t i = 0; i < n; ++i) {
          const float d2 = Dist2(block.px[i] - x.x(), block.py[i] - x.y(), block.pz[i] - x.z());
          block.d2[i] = d2;
          knn[kept] = d2;
          kept += d2 <= r2 ? 1 : 0;
        }
      }
      knn.resize(kept);
    } else if (adaptive) {
      for (std::size_t i = 0; i < n; ++i) {
        block.d2[i] = Dist2(block.px[i] - x.x(), block.py[i] - x.y(), block.pz[i] - x.z());
      }
    }
  }

  // Scale h: given, global, from the data's scale field, or h_scale times the mean distance
  // to the k nearest samples.
  double h = h_fixed > 0.0 ? h_fixed : options.h;
  if (from_field) h = field.At(x);
  if (adaptive) {
    const double factor = options.h_scale > 0.0 ? options.h_scale : kFallbackHScale;
    h = factor * MeanKnnDistance(x, covered, &scratch, nullptr, prefilter);
  }
  if (!(h > 0.0) || !std::isfinite(h)) return result;  // all k nearest coincide with x
  result.h = static_cast<float>(h);
  const float neg_inv_h2 = static_cast<float>(-1.0 / (h * h));
  const float cutoff = static_cast<float>(options.cutoff * h);
  const float cutoff2 = cutoff * cutoff;
  const float gather_radius = kGatherSlack * cutoff;

  // The support is gathered once around x and again only when x_r leaves the gathered ball:
  // from the block when its guaranteed ball around the centre holds the gathered one (the
  // same samples in the same order as Gather), else from the grid.
  auto gather_all = [&](const Eigen::Vector3f& center, bool at_x) {
    const Block& block = scratch.block;
    const float cover = std::min((center - block.lo).minCoeff(), (block.hi - center).minCoeff()) -
                        0.01f * cell_size;
    if (gather_radius > cover) {
      Gather(center, gather_radius, &scratch);
      return;
    }
    const float r2 = gather_radius * gather_radius;
    const std::size_t n = block.index.size();
    scratch.index.resize(n + kLanes);
    scratch.gx.resize(n + kLanes);
    scratch.gy.resize(n + kLanes);
    scratch.gz.resize(n + kLanes);
    // At x the block's distances are those of this centre.
    const float* d2 = at_x && adaptive ? block.d2.data() : nullptr;
#if defined(__x86_64__)
    const std::size_t kept =
        kWidestLanes ? FilterBlock16(block, n, center, r2, d2, scratch.index.data(),
                                     scratch.gx.data(), scratch.gy.data(), scratch.gz.data())
        : kWideLanes ? FilterBlock8(block, n, center, r2, d2, scratch.index.data(),
                                    scratch.gx.data(), scratch.gy.data(), scratch.gz.data())
                     : FilterBlockScalar(block, n, center, r2, d2, scratch.index.data(),
                                         scratch.gx.data(), scratch.gy.data(), scratch.gz.data());
#else
    const std::size_t kept =
        FilterBlockScalar(block, n, center, r2, d2, scratch.index.data(), scratch.gx.data(),
                          scratch.gy.data(), scratch.gz.data());
#endif
    scratch.index.resize(kept);
    scratch.Pad(3.0f * gather_radius);
  };
  // A probe's moved sample takes its new place (it stays in the gathered set: it is moved by
  // less than the gather's slack).
  auto gather = [&](const Eigen::Vector3f& center, bool at_x) {
    gather_all(center, at_x);
    if (moved_sample < 0) return;
    const Eigen::Vector3f offset = probe->sample_at - center;
    for (std::size_t i = 0; i < scratch.size(); ++i) {
      if (scratch.index[i] != static_cast<std::uint32_t>(moved_sample)) continue;
      scratch.gx[i] = offset.x();
      scratch.gy[i] = offset.y();
      scratch.gz[i] = offset.z();
    }
  };
  Eigen::Vector3d gather_center = x.cast<double>();
  gather(x, true);
  auto offset_from_gather = [&](const Eigen::Vector3d& xr) -> Eigen::Vector3f {
    if ((xr - gather_center).norm() + cutoff > gather_radius) {
      gather_center = xr;
      gather(xr.cast<float>(), false);
    }
    return (xr - gather_center).cast<float>();
  };

  // Reference plane H (paper §4.2): weighted least squares with weights centred at x_r, the
  // projection of x onto H, iterated from x_r = x until x_r stops moving. H passes through
  // the weighted mean of the samples; its normal is the weighted covariance's smallest
  // eigenvector.
  //
  // The iteration converges linearly: with noise comparable to h the distance d of x from H
  // shrinks its error by a nearly constant factor q per step (0.6 for noise sigma ~ h), which
  // would take 10-15 planes. After every two plain steps from x_r = x - d0 n, giving d1 and
  // d2, x_r jumps to Aitken's extrapolation d2 + (d2 - d1) q / (1 - q), q = (d2 - d1) /
  // (d1 - d0), when 0 < q < 1 (the factor q / (1 - q) capped at kMaxAitkenFactor). Convergence
  // is only ever declared on a plain step, so the result is the same fixed point: when x_r
  // moved by less than tolerance * h, or when the distance still to go, about move |q| /
  // (1 - |q|) for a contraction |q| < 1/2 seen on the last two plain steps in a row, is below
  // it (with small noise q is a few hundredths, and the second plane is already as close as
  // the third would confirm).
  const Eigen::Vector3d xd = x.cast<double>();
  Eigen::Vector3d xr = xd;
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
  bool converged = false;
  // Where the weights in the scratch buffers are centred, and how many samples they hold.
  Eigen::Vector3d weighed_at = xr;
  Eigen::Vector3f weighed_offset = Eigen::Vector3f::Zero();  // from the gather centre
  int weighed_samples = 0;
  double weighed_total = 0.0;
  double history[3] = {0.0, 0.0, 0.0};  // d of the last plain steps, from the last jump
  double last_eigenvalue = 0.0;         // the last plane's smallest covariance eigenvalue (0: none)
  int plain_steps = 0;
  // |q| of the last two plain steps in a row when below 1: the iteration's contraction, from
  // which the remaining distance to the fixed point is estimated (1: not known).
  double contraction = 1.0;
  bool reweigh = false;  // converged by that estimate, x_r moved on from the last weighing
  // The last kCycleMemory planes: where their weights were centred, their projection of x and
  // their normal (slot iteration % kCycleMemory).
  std::array<Eigen::Vector3d, kCycleMemory> centred_at, projected, plane_normal;
  for (int iteration = 1; iteration <= options.max_iterations; ++iteration) {
    const Eigen::Vector3f o = offset_from_gather(xr);
    const PlaneMoments m = WeighPass(o, cutoff2, neg_inv_h2, &scratch);
    const int samples = m.samples;
    weighed_at = xr;
    weighed_offset = o;
    weighed_samples = samples;
    result.iterations = iteration;
    result.samples = samples;
    if (samples < 3) return result;
    const double total = m.w;
    weighed_total = total;
    if (!(total > 0.0)) return result;
    // The weighted covariance about the weighted mean, by reciprocals (one division each for
    // the weight sum and the scale).
    const double inv_total = 1.0 / total;
    const Eigen::Vector3d mean = Eigen::Vector3d(m.x, m.y, m.z) * inv_total;
    const double cxx = m.xx * inv_total - mean.x() * mean.x();
    const double cxy = m.xy * inv_total - mean.x() * mean.y();
    const double cxz = m.xz * inv_total - mean.x() * mean.z();
    const double cyy = m.yy * inv_total - mean.y() * mean.y();
    const double cyz = m.yz * inv_total - mean.y() * mean.z();
    const double czz = m.zz * inv_total - mean.z() * mean.z();
    const double scale = std::max(
        {std::abs(cxx), std::abs(cxy), std::abs(cxz), std::abs(cyy), std::abs(cyz), std::abs(czz)});
    if (!(scale > kCoincidentSpread * h * h) || !std::isfinite(scale)) return result;
    const double inv_scale = 1.0 / scale;
    Eigen::Matrix3d scaled;
    scaled << cxx * inv_scale, cxy * inv_scale, cxz * inv_scale,  //
        cxy * inv_scale, cyy * inv_scale, cyz * inv_scale,        //
        cxz * inv_scale, cyz * inv_scale, czz * inv_scale;
    Eigen::Vector3d smallest;
    double root = 0.0;
    const double guess = last_eigenvalue > 0.0 ? last_eigenvalue / scale : 0.0;
    last_eigenvalue = 0.0;
    if (SmallestEigenvector(scaled, guess, &smallest, &root)) {
      last_eigenvalue = root * scale;
      normal = CanonicalSign(smallest);
    } else {
      const PlaneFit plane =
          PlaneOfScaledCovariance(mean, scaled, scale, kFloatMomentsCollinearRatio);
      if (plane.dimension < 2) return result;  // collinear: no plane
      normal = plane.normal;
    }
    if (!normal.allFinite()) return result;
    const Eigen::Vector3d centroid = xr + mean;
    const double d = normal.dot(xd - centroid);
    const Eigen::Vector3d next = xd - d * normal;
    const double move = (next - xr).norm();
    const int slot = iteration % kCycleMemory;
    centred_at[slot] = xr;
    projected[slot] = next;
    plane_normal[slot] = normal;
    xr = next;
    if (plain_steps >= 1) {
      const double previous_step = history[plain_steps] - history[plain_steps - 1];
      const double q = previous_step != 0.0 ? (d - history[plain_steps]) / previous_step : 1.0;
      if (std::abs(q) < 1.0) contraction = std::abs(q);
    }
    // Converged: x_r moved by less than tolerance * h, or the distance still to go, about
    // move * |q| / (1 - |q|) for a contraction |q| < 1/2, is below it.
    const double tolerance = tolerance_h * h;
    if (move < tolerance ||
        (contraction < 0.5 && move * contraction < tolerance * (1.0 - contraction))) {
      converged = true;
      reweigh = !(move < tolerance);
      break;
    }
    // A cycle (see MlsOptions::stop_cycles): the planes would repeat until the cap, which ends
    // on plane max_iterations, i.e. on this plane or the one before by parity.
    if (options.stop_cycles && InTwoCycle(centred_at, iteration, tolerance_h * h)) {
      const int last = (iteration - (options.max_iterations - iteration) % 2) % kCycleMemory;
      xr = projected[last];
      normal = plane_normal[last];
      break;
    }
    history[++plain_steps] = d;
    if (plain_steps == 2) {
      const double step1 = history[1] - history[0];
      const double step2 = history[2] - history[1];
      const double q = step1 != 0.0 ? step2 / step1 : 0.0;
      if (q > -1.0 && q < 1.0) {
        const double jump = history[2] + step2 * std::min(q / (1.0 - q), kMaxAitkenFactor);
        xr = xd - jump * normal;
        history[0] = jump;
      } else {
        history[0] = history[2];
      }
      plain_steps = 0;
    }
  }

  // Tangent frame of H.
  int least = 0;
  for (int i = 1; i < 3; ++i) {
    if (std::abs(normal[i]) < std::abs(normal[least])) least = i;
  }
  const Eigen::Vector3d axis = Eigen::Vector3d::Unit(least);
  const Eigen::Vector3d eu = (axis - axis.dot(normal) * normal).normalized();
  const Eigen::Vector3d ev = normal.cross(eu);

  // The weighted moments of the polynomial fit over (u, v) / h and the weighted mean sample
  // normal (orientation only). Converged by its step, x_r moved by less than tolerance * h
  // since the last weighing: those weights are reused (the fit's offsets are taken from the
  // final x_r), which shifts the weight centre by at most tolerance * h and saves a pass.
  // Otherwise (converged by the estimate, or not converged) the samples are weighed again at
  // the final x_r.
  int samples = weighed_samples;
  double total = weighed_total;
  if (!converged || reweigh) {
    const Eigen::Vector3f o = offset_from_gather(xr);
    const PlaneMoments m = WeighPass(o, cutoff2, neg_inv_h2, &scratch);
    samples = m.samples;
    total = samples > 0 ? static_cast<double>(m.w) : 0.0;
    weighed_at = xr;
    weighed_offset = o;
  }
  const Eigen::Vector3d shift = xr - weighed_at;  // final x_r relative to the weight centre
  result.samples = samples;
  if (samples < 3 || !(total > 0.0)) {
    // The final x_r moved away from every sample (a far-off x): keep x.
    result.position = x;
    result.normal = hint_unit;
    return result;
  }
  Eigen::Vector3d reference = hint_unit.cast<double>();
  if (reference.squaredNorm() == 0.0 && !normals.empty()) {
    Eigen::Vector3d normal_sum = Eigen::Vector3d::Zero();
    for (std::size_t i = 0; i < scratch.size(); ++i) {
      if (scratch.w[i] > 0.0f)
        normal_sum += scratch.w[i] * normals[scratch.index[i]].cast<double>();
    }
    if (normal_sum.allFinite()) reference = normal_sum;
  }
  auto orient = [&](Eigen::Vector3d n) {
    if (reference.squaredNorm() > 0.0 && n.dot(reference) < 0.0) n = -n;
    return n;
  };

  // x's height above the plane (x_r is its foot on it).
  const double x_height = (xd - xr).dot(normal);
  // Plane result (degree 1, or the fallback of degree 2).
  auto plane_result = [&](MlsOutcome outcome) {
    result.position = xr.cast<float>();
    result.normal = orient(normal).cast<float>();
    result.outcome = outcome;
    if (fit != nullptr) fit->residual = x_height;
    return result;
  };
  if (options.degree == 1) {
    return plane_result(converged ? MlsOutcome::kProjected : MlsOutcome::kNotConverged);
  }
  if (samples < 6) return plane_result(MlsOutcome::kPlaneFallback);

  // Plane coordinates (u, v) / h and heights f of the samples, and their moments.
  const Eigen::Vector3f euh = (eu / h).cast<float>();
  const Eigen::Vector3f evh = (ev / h).cast<float>();
  const Eigen::Vector3f nf = normal.cast<float>();
  const float u0 = static_cast<float>(shift.dot(eu) / h);
  const float v0 = static_cast<float>(shift.dot(ev) / h);
  const float f0 = static_cast<float>(shift.dot(normal));
  double mom[15];
  double fmom[6];
  double spread[2] = {0.0, 0.0};
  if (options.shrink || fit != nullptr) {
    PolynomialPass<true>(weighed_offset, euh, evh, nf, u0, v0, f0, scratch, mom, fmom, spread);
  } else {
    PolynomialPass<false>(weighed_offset, euh, evh, nf, u0, v0, f0, scratch, mom, fmom, spread);
  }

  // Moments sum w u^a v^b (a + b <= 4) and sum w f u^a v^b (a + b <= 2).
  const double m_u = mom[1], m_v = mom[2];
  const double m_uu = mom[3], m_uv = mom[4], m_vv = mom[5];

  // One-sided neighbourhood: the origin is far from the weighted (u, v) distribution.
  const Eigen::Vector2d uv_mean = Eigen::Vector2d(m_u, m_v) / total;
  Eigen::Matrix2d uv_cov;
  uv_cov << m_uu, m_uv, m_uv, m_vv;
  uv_cov = uv_cov / total - uv_mean * uv_mean.transpose();
  if (!(uv_cov.determinant() > 0.0)) return plane_result(MlsOutcome::kPlaneFallback);
  const double mahalanobis2 = uv_mean.dot(uv_cov.inverse() * uv_mean);
  if (!(mahalanobis2 <= kOneSidedSigma * kOneSidedSigma)) {
    return plane_result(MlsOutcome::kPlaneFallback);
  }

  const double m_uuu = mom[6], m_uuv = mom[7];
  const double m_uvv = mom[8], m_vvv = mom[9];
  const double m_u4 = mom[10];
  const double m_u3v = mom[11];
  const double m_u2v2 = mom[12];
  const double m_uv3 = mom[13];
  const double m_v4 = mom[14];
  // Normal equations of g(u, v) = c0 + c1 u + c2 v + c3 u^2 + c4 u v + c5 v^2.
  const double a[6][6] = {
      {total, m_u, m_v, m_uu, m_uv, m_vv},        {m_u, m_uu, m_uv, m_uuu, m_uuv, m_uvv},
      {m_v, m_uv, m_vv, m_uuv, m_uvv, m_vvv},     {m_uu, m_uuu, m_uuv, m_u4, m_u3v, m_u2v2},
      {m_uv, m_uuv, m_uvv, m_u3v, m_u2v2, m_uv3}, {m_vv, m_uvv, m_vvv, m_u2v2, m_uv3, m_v4}};
  double coeff[6];
  NestedPlane plane;
  if (!SolveNormalEquations(a, fmom, coeff, options.shrink || fit != nullptr ? &plane : nullptr)) {
    return plane_result(MlsOutcome::kPlaneFallback);
  }
  if (fit != nullptr) fit->noise2 = FitNoiseVariance(total, spread, fmom, coeff);
  if (options.shrink) ShrinkTowardsPlane(total, spread, fmom, plane, coeff);
  if (fit != nullptr) fit->residual = x_height - coeff[0];

  // x projected onto the polynomial: x_r + g(0, 0) n; the normal from the gradient of g.
  const double inv_h = 1.0 / h;
  const Eigen::Vector3d position = xr + coeff[0] * normal;
  const Eigen::Vector3d gradient_normal =
      (normal - (coeff[1] * inv_h) * eu - (coeff[2] * inv_h) * ev).normalized();
  if (!position.allFinite() || !gradient_normal.allFinite()) {
    return plane_result(MlsOutcome::kPlaneFallback);
  }
  result.position = position.cast<float>();
  result.normal = orient(gradient_normal).cast<float>();
  result.outcome = converged ? MlsOutcome::kProjected : MlsOutcome::kNotConverged;
  return result;
}

absl::StatusOr<std::vector<MlsProjection>> ProjectAll(const MlsSurface& surface,
                                                      std::span<const Eigen::Vector3f> xs,
                                                      std::span<const Eigen::Vector3f> hints,
                                                      int threads, const Interrupter* interrupter,
                                                      MlsStats* stats) {
  if (!hints.empty() && hints.size() != xs.size()) {
    return absl::InvalidArgumentError(
        absl::StrFormat("ProjectAll: %d hints for %d points (give none or one per point)",
                        hints.size(), xs.size()));
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("mls projection cancelled");
  std::vector<MlsProjection> out;
  out.reserve(xs.size());
  AdviseHugePages(out.data(), xs.size() * sizeof(MlsProjection));
  out.resize(xs.size());
  // Cell by cell, so that the queries of a cell share its candidate block.
  const std::vector<std::uint32_t> order = surface.SpatialOrder(xs, threads);
  std::mutex stats_mutex;
  MlsStats total;
  std::atomic<std::size_t> done{0};
  constexpr std::size_t kGrain = 512;
  const bool ok =
      ParallelFor(xs.size(), kGrain, threads, interrupter, [&](std::size_t begin, std::size_t end) {
        MlsStats local;
        // The points are visited out of storage order: read the
        // chunk's points (and hints) first and write its results
        // last, in loops whose memory accesses overlap.
        thread_local std::vector<Eigen::Vector3f> chunk_xs;
        thread_local std::vector<Eigen::Vector3f> chunk_hints;
        thread_local std::vector<MlsProjection> chunk_out;
        const std::size_t m = end - begin;
        chunk_xs.resize(m);
        chunk_out.resize(m);
        for (std::size_t j = 0; j < m; ++j) {
          chunk_xs[j] = xs[order[begin + j]];
        }
        if (!hints.empty()) {
          chunk_hints.resize(m);
          for (std::size_t j = 0; j < m; ++j) {
            chunk_hints[j] = hints[order[begin + j]];
          }
        }
        for (std::size_t j = 0; j < m; ++j) {
          std::optional<Eigen::Vector3f> hint;
          if (!hints.empty()) hint = chunk_hints[j];
          chunk_out[j] = surface.Project(chunk_xs[j], hint);
          local.Add(chunk_out[j].outcome);
        }
        for (std::size_t j = 0; j < m; ++j) {
          out[order[begin + j]] = chunk_out[j];
        }
        {
          std::lock_guard<std::mutex> lock(stats_mutex);
          total.Merge(local);
        }
        const std::size_t finished = done.fetch_add(end - begin) + (end - begin);
        ReportProgress(interrupter, "mls",
                       static_cast<double>(finished) / static_cast<double>(xs.size()));
      });
  if (!ok) return absl::CancelledError("mls projection cancelled");
  if (stats != nullptr) stats->Merge(total);
  return out;
}

std::vector<Slot> SlotsNear(const PointSet& points, const HashGrid& grid,
                            const Eigen::AlignedBox3f& box, float margin) {
  std::vector<Slot> slots;
  if (box.isEmpty()) return slots;
  const float m = std::isfinite(margin) ? std::max(margin, 0.0f) : 0.0f;
  const Eigen::AlignedBox3f grown(box.min() - Eigen::Vector3f::Constant(m),
                                  box.max() + Eigen::Vector3f::Constant(m));
  grid.ForEachInBox(points, grown, [&](Slot slot) {
    if (points.is_live(slot)) slots.push_back(slot);
  });
  SortSlots(&slots);
  return slots;
}

float MlsSupportMargin(const MlsOptions& options, float spacing) {
  if (options.h > 0.0) return static_cast<float>(options.cutoff * options.h);
  const double kth =
      std::sqrt(static_cast<double>(options.k) / 3.14159265358979323846) * std::max(0.0f, spacing);
  const double factor = options.h_scale > 0.0 ? options.h_scale : MlsLargestScaleFactor();
  return static_cast<float>(options.cutoff * factor * kth);
}

std::vector<double> ScaleQuantiles(std::span<const MlsProjection> projections) {
  std::vector<float> hs;
  hs.reserve(projections.size());
  for (const MlsProjection& p : projections) {
    if (p.h > 0.0f) hs.push_back(p.h);
  }
  if (hs.empty()) return {};
  std::sort(hs.begin(), hs.end());
  auto at = [&](double q) {
    const auto i = static_cast<std::size_t>(q * static_cast<double>(hs.size()));
    return static_cast<double>(hs[std::min(hs.size() - 1, i)]);
  };
  return {hs.front(), at(0.1), at(0.5), at(0.9), hs.back()};
}

void AddScaleStats(const MlsScaleReport& report, std::span<const double> quantiles,
                   std::map<std::string, double>* stats) {
  static constexpr const char* kKeys[] = {"h_min", "h_p10", "h_p50", "h_p90", "h_max"};
  for (std::size_t q = 0; q < quantiles.size() && q < 5; ++q) (*stats)[kKeys[q]] = quantiles[q];
  // To four significant digits: its last bits follow the samples' storage order (the fits'
  // float sums), which the choice of h does not (ChooseScales).
  double noise = report.noise;
  if (noise > 0.0 && std::isfinite(noise)) {
    const double unit = std::pow(10.0, std::floor(std::log10(noise)) - 3.0);
    noise = std::round(noise / unit) * unit;
  }
  (*stats)["noise"] = noise;
  (*stats)["scale_probes"] = static_cast<double>(report.probes);
  (*stats)["scale_regions"] = static_cast<double>(report.regions);
  // Every level, so that the keys do not depend on the data.
  for (std::size_t j = 0; j < report.levels.size(); ++j) {
    (*stats)[absl::StrFormat("share_h%.2f", report.levels[j])] =
        j < report.share.size() ? report.share[j] : 0.0;
  }
}

double MlsLargestScaleFactor() { return kFirstScale * std::pow(kScaleStep, kScaleLevels - 1); }

int MlsPassLanes() { return kWidestLanes ? 16 : kWideLanes ? 8 : 4; }

}  // namespace scanclean
