// The gather kernels of the MLS projection: the candidate-block filters (scalar, AVX2,
// AVX-512), the grid-run filter of Gather, the k-nearest distance pass and ranking, the lane
// choice of the process, and the per-thread scratch (declared in mls_internal.h).
#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <limits>

#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include "server/core/mls_internal.h"

namespace scanclean {
namespace mls_internal {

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

// Eight lanes at SimdLevel::kAvx2, sixteen for the weight and polynomial passes at kAvx512
// (decided once per process; SCANCLEAN_SIMD=avx2 or baseline lets tests cover the narrower
// paths on any machine).
const bool kWideLanes = ActiveSimdLevel() >= SimdLevel::kAvx2;
const bool kWidestLanes = ActiveSimdLevel() >= SimdLevel::kAvx512;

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
[[SCANCLEAN_TARGET_AVX2]] std::size_t FilterBlock8(const Block& block, std::size_t n,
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

// Dist2 of sixteen offsets at once, with its bits.
[[SCANCLEAN_TARGET_AVX512, gnu::always_inline]] inline __m512 Dist2x16(__m512 dx, __m512 dy,
                                                                       __m512 dz) {
  return _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(dx, dx), _mm512_mul_ps(dy, dy)),
                       _mm512_mul_ps(dz, dz));
}

// Appends the lanes of `mask` of the offsets and indices after the first `kept` outputs (the
// kept lanes compressed within a register, then stored whole: the outputs have room for
// kept + 16); returns the new count.
[[SCANCLEAN_TARGET_AVX512, gnu::always_inline]] inline std::size_t Keep16(
    __mmask16 mask, __m512 dx, __m512 dy, __m512 dz, __m512i ids, std::size_t kept,
    std::uint32_t* out_index, float* out_x, float* out_y, float* out_z) {
  _mm512_storeu_ps(out_x + kept, _mm512_maskz_compress_ps(mask, dx));
  _mm512_storeu_ps(out_y + kept, _mm512_maskz_compress_ps(mask, dy));
  _mm512_storeu_ps(out_z + kept, _mm512_maskz_compress_ps(mask, dz));
  _mm512_storeu_si512(out_index + kept, _mm512_maskz_compress_epi32(mask, ids));
  return kept + static_cast<std::size_t>(__builtin_popcount(static_cast<unsigned>(mask)));
}

// FilterBlockScalar sixteen samples at a time (AVX-512; out_* have room for n + 16).
[[SCANCLEAN_TARGET_AVX512]] std::size_t FilterBlock16(const Block& block, std::size_t n,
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
[[SCANCLEAN_TARGET_AVX512]] std::size_t TakeRange16(const float* xs, const float* ys,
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

// The block's squared distances to x into d2 (Dist2 of the same offsets), and those within
// sqrt(r2), in block order, into `near` (room for n + 8); returns how many are near.
[[SCANCLEAN_TARGET_AVX2]] std::size_t DistancePass8(const Block& block, std::size_t n,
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
[[SCANCLEAN_TARGET_AVX2]] void SmallestSorted8(const float* d, std::size_t n, std::size_t m,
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

}  // namespace mls_internal
}  // namespace scanclean
