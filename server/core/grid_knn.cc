#include "server/core/grid_knn.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <bit>
#include <cfloat>
#include <cmath>
#include <limits>
#include <memory>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif
#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include "server/core/simd.h"

namespace scanclean {
namespace {

// At most this many cells per indexed point (plus a few): a sparse cloud gets coarser cells.
constexpr double kMaxCellsPerPoint = 2.0;
// The k-th squared distance must stay this fraction below the squared distance to the
// scanned block's boundary (after the margin), so that float rounding of either cannot hide
// a point outside the block that is nearer or tied.
constexpr double kBoundSlack = 1e-5;

// (squared distance, index) as one integer with the same order: a squared distance is a
// non-negative float (never -0 nor NaN here), whose bit pattern orders as its value.
inline std::uint64_t Key(float dist2, Slot id) {
  return std::uint64_t{std::bit_cast<std::uint32_t>(dist2)} << 32 | id;
}

// A query's list: keys ascending; `worst` is the last key once the list is full (before, a
// key just past the caller's bound, or all ones for none).
// Past the entries of a wide list: above every key (whose distance bits leave the sign bit 0).
constexpr std::uint64_t kEmptyKey = 0x7fffffffffffffffULL;

struct KeyList {
  std::uint64_t* keys = nullptr;  // 32-byte aligned, `wide` blocks of four for InsertWide
  std::size_t count = 0;
  std::size_t cap = 0;
  std::size_t wide = 0;
  std::uint64_t worst = ~std::uint64_t{0};

  bool Bounded() const { return worst != ~std::uint64_t{0}; }
  float WorstDist2() const { return std::bit_cast<float>(static_cast<std::uint32_t>(worst >> 32)); }
  // The squared distance a candidate must not exceed to be tested (+inf while unbounded).
  float Limit() const { return Bounded() ? WorstDist2() : std::numeric_limits<float>::infinity(); }
  void Insert(float dist2, Slot id) {
    const std::uint64_t key = Key(dist2, id);
    if (key >= worst) return;
    std::size_t i = count < cap ? count++ : cap - 1;
    while (i > 0 && key < keys[i - 1]) {
      keys[i] = keys[i - 1];
      --i;
    }
    keys[i] = key;
    if (count == cap) worst = keys[cap - 1];
  }
};

// The candidates [begin, end) of the coordinate arrays into `list`. Their squared distances
// are computed with the same float operations in the same order as SquaredDistance (so the
// same bits), several at a time where the processor allows, and only those not beyond the
// list's last distance go on to the exact key test: most candidates of a dense query fail the
// first test. The arrays are padded with +inf past the last run (GridKnn::kPad).
#if !defined(__SSE2__)
void ScanScalar(const float* xs, const float* ys, const float* zs, const Slot* ids,
                std::uint32_t begin, std::uint32_t end, const Eigen::Vector3f& q, KeyList* list) {
  for (std::uint32_t e = begin; e < end; ++e) {
    list->Insert(SquaredDistance(q, Eigen::Vector3f(xs[e], ys[e], zs[e])), ids[e]);
  }
}
#endif

#if defined(__SSE2__)
void Scan4(const float* xs, const float* ys, const float* zs, const Slot* ids, std::uint32_t begin,
           std::uint32_t end, const Eigen::Vector3f& q, KeyList* list) {
  const __m128 qx = _mm_set1_ps(q.x());
  const __m128 qy = _mm_set1_ps(q.y());
  const __m128 qz = _mm_set1_ps(q.z());
  for (std::uint32_t e = begin; e < end; e += 4) {
    const __m128 dx = _mm_sub_ps(qx, _mm_loadu_ps(xs + e));
    const __m128 dy = _mm_sub_ps(qy, _mm_loadu_ps(ys + e));
    const __m128 dz = _mm_sub_ps(qz, _mm_loadu_ps(zs + e));
    const __m128 d2 =
        _mm_add_ps(_mm_add_ps(_mm_mul_ps(dx, dx), _mm_mul_ps(dy, dy)), _mm_mul_ps(dz, dz));
    int mask = _mm_movemask_ps(_mm_cmple_ps(d2, _mm_set1_ps(list->Limit())));
    if (end - e < 4) mask &= (1 << (end - e)) - 1;
    if (mask == 0) continue;
    alignas(16) float lanes[4];
    _mm_store_ps(lanes, d2);
    for (; mask != 0; mask &= mask - 1) {
      const int lane = std::countr_zero(static_cast<unsigned>(mask));
      list->Insert(lanes[lane], ids[e + static_cast<std::uint32_t>(lane)]);
    }
  }
}
#endif

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define SCANCLEAN_GRID_KNN_WIDE 1
// Lists of up to this many blocks of four keys are kept by InsertWide.
constexpr std::size_t kWideInsertBlocks = 16;
// KeyList::Insert without a data-dependent loop: the whole array of keys (`list->wide`
// blocks of four, sorted, kEmptyKey past the entries) moves up by one from the first key
// above the new one, four at a time; the new key takes the first place that moved. The
// insertion loop's exit, whose place varies from key to key, mispredicts about once per
// insertion; this costs a fixed few instructions per block instead, which wins for the short
// lists of the classifiers (up to kWideInsertBlocks blocks; longer lists keep the loop).
[[SCANCLEAN_TARGET_AVX2]] inline void InsertWide(float dist2, Slot id, KeyList* list) {
  const std::uint64_t key = Key(dist2, id);
  if (key >= list->worst) return;
  const __m256i k = _mm256_set1_epi64x(static_cast<long long>(key));
  __m256i carry = _mm256_set1_epi64x(static_cast<long long>(kEmptyKey));  // none before lane 0
  __m256i carry_above = _mm256_setzero_si256();
  auto* block = reinterpret_cast<__m256i*>(list->keys);
  for (std::size_t b = 0; b < list->wide; ++b) {
    const __m256i v = _mm256_load_si256(block + b);
    const __m256i above = _mm256_cmpgt_epi64(v, k);
    // The previous entries of each lane: [carry, v0, v1, v2], and whether they are above.
    const __m256i previous = _mm256_blend_epi32(_mm256_permute4x64_epi64(v, 0x90), carry, 0x03);
    const __m256i previous_above =
        _mm256_blend_epi32(_mm256_permute4x64_epi64(above, 0x90), carry_above, 0x03);
    const __m256i moved = _mm256_blendv_epi8(k, previous, previous_above);
    _mm256_store_si256(block + b, _mm256_blendv_epi8(v, moved, above));
    carry = _mm256_permute4x64_epi64(v, 0xff);
    carry_above = _mm256_permute4x64_epi64(above, 0xff);
  }
  if (list->count < list->cap) ++list->count;
  if (list->count == list->cap) list->worst = list->keys[list->cap - 1];
}

// Eight at a time (AVX2 without FMA, so that nothing contracts: the same bits as above).
[[SCANCLEAN_TARGET_AVX2]] void Scan8(const float* xs, const float* ys, const float* zs,
                                     const Slot* ids, std::uint32_t begin, std::uint32_t end,
                                     const Eigen::Vector3f& q, KeyList* list) {
  const __m256 qx = _mm256_set1_ps(q.x());
  const __m256 qy = _mm256_set1_ps(q.y());
  const __m256 qz = _mm256_set1_ps(q.z());
  const bool short_list = list->wide <= kWideInsertBlocks;
  for (std::uint32_t e = begin; e < end; e += 8) {
    const __m256 dx = _mm256_sub_ps(qx, _mm256_loadu_ps(xs + e));
    const __m256 dy = _mm256_sub_ps(qy, _mm256_loadu_ps(ys + e));
    const __m256 dz = _mm256_sub_ps(qz, _mm256_loadu_ps(zs + e));
    const __m256 d2 = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy)),
                                    _mm256_mul_ps(dz, dz));
    unsigned mask = static_cast<unsigned>(
        _mm256_movemask_ps(_mm256_cmp_ps(d2, _mm256_set1_ps(list->Limit()), _CMP_LE_OQ)));
    if (end - e < 8) mask &= (1u << (end - e)) - 1;
    if (mask == 0) continue;
    alignas(32) float lanes[8];
    _mm256_store_ps(lanes, d2);
    for (; mask != 0; mask &= mask - 1) {
      const int lane = std::countr_zero(mask);
      if (short_list) {
        InsertWide(lanes[lane], ids[e + static_cast<std::uint32_t>(lane)], list);
      } else {
        list->Insert(lanes[lane], ids[e + static_cast<std::uint32_t>(lane)]);
      }
    }
  }
}

const bool kHasAvx2 = ActiveSimdLevel() >= SimdLevel::kAvx2;
#endif

// Eight lanes at SimdLevel::kAvx2 (decided once per process, or by a test).
#if defined(SCANCLEAN_GRID_KNN_WIDE)
bool wide_scan = kHasAvx2;
#else
bool wide_scan = false;
#endif

}  // namespace

bool GridKnnWideScan() { return wide_scan; }

void SetGridKnnWideScanForTesting(bool wide) {
#if defined(SCANCLEAN_GRID_KNN_WIDE)
  wide_scan = wide && kHasAvx2;
#else
  (void)wide;
#endif
}

void GridKnn::Build(std::span<const Eigen::Vector3f> points, float cell) {
  xs_.clear();
  ys_.clear();
  zs_.clear();
  ids_.clear();
  start_.clear();
  dims_[0] = dims_[1] = dims_[2] = 0;
  Eigen::AlignedBox3f box;
  std::size_t finite = 0;
  for (const Eigen::Vector3f& p : points) {
    if (!p.allFinite()) continue;
    box.extend(p);
    ++finite;
  }
  if (finite == 0) return;
  if (!(cell > 0.0f) || !std::isfinite(cell)) cell = std::max(box.sizes().maxCoeff(), FLT_MIN);
  const double limit = kMaxCellsPerPoint * static_cast<double>(finite) + 64.0;
  for (;;) {
    double cells = 1.0;
    for (int a = 0; a < 3; ++a) {
      cells *= std::floor(static_cast<double>(box.sizes()[a]) / cell) + 1.0;
    }
    if (cells <= limit) break;
    cell *= 1.25f;
  }
  cell_ = cell;
  inv_cell_ = 1.0f / cell;
  lo_ = box.min();
  for (int a = 0; a < 3; ++a) {
    dims_[a] = static_cast<int>(std::floor(static_cast<double>(box.sizes()[a]) / cell)) + 1;
  }
  const float magnitude =
      std::max(box.min().cwiseAbs().maxCoeff(), box.max().cwiseAbs().maxCoeff());
  margin_ = 1e-3f * cell + 64.0f * FLT_EPSILON * (magnitude + cell);

  auto cell_of = [this](const Eigen::Vector3f& p) {
    int c[3];
    for (int a = 0; a < 3; ++a) {
      const int i = static_cast<int>((p[a] - lo_[a]) * inv_cell_);
      c[a] = std::clamp(i, 0, dims_[a] - 1);
    }
    return CellIndex(c[0], c[1], c[2]);
  };
  const std::size_t cells = static_cast<std::size_t>(dims_[0]) * dims_[1] * dims_[2];
  start_.assign(cells + 1, 0);
  std::vector<std::uint32_t> cell_index(points.size(), 0);
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (!points[i].allFinite()) continue;
    cell_index[i] = static_cast<std::uint32_t>(cell_of(points[i]));
    ++start_[cell_index[i] + 1];
  }
  for (std::size_t c = 0; c < cells; ++c) start_[c + 1] += start_[c];
  const float inf = std::numeric_limits<float>::infinity();
  xs_.assign(finite + kPad, inf);
  ys_.assign(finite + kPad, inf);
  zs_.assign(finite + kPad, inf);
  ids_.resize(finite);
  std::vector<std::uint32_t> next(start_.begin(), start_.end() - 1);
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (!points[i].allFinite()) continue;
    const std::uint32_t at = next[cell_index[i]]++;
    xs_[at] = points[i].x();
    ys_[at] = points[i].y();
    zs_[at] = points[i].z();
    ids_[at] = static_cast<Slot>(i);
  }
}

bool GridKnn::Knn(const Eigen::Vector3f& query, int k, int max_ring, std::vector<Neighbor>* out,
                  float max_dist2) const {
  out->clear();
  if (k <= 0 || ids_.empty() || !query.allFinite()) return false;
  // The query's cell, or the nearest cell of the grid for a query off it: the rings then grow
  // from that cell, and the bounds below (distances to the scanned block's faces) hold as well.
  int c[3];
  for (int a = 0; a < 3; ++a) {
    const float t = (query[a] - lo_[a]) * inv_cell_;
    c[a] = t <= 0.0f                               ? 0
           : t >= static_cast<float>(dims_[a] - 1) ? dims_[a] - 1
                                                   : static_cast<int>(t);
  }
  const std::size_t cap = std::min<std::size_t>(static_cast<std::size_t>(k), ids_.size());
  constexpr std::size_t kStackKeys = 64;
  alignas(32) std::uint64_t stack_keys[kStackKeys];
  std::vector<std::uint64_t> heap_keys;
  KeyList list;
  list.keys = stack_keys;
  list.cap = cap;
  list.wide = (cap + 3) / 4;
  if (list.wide * 4 > kStackKeys) {
    heap_keys.resize(list.wide * 4 + 3);  // room to align to 32 bytes
    void* at = heap_keys.data();
    std::size_t space = heap_keys.size() * sizeof(std::uint64_t);
    list.keys = static_cast<std::uint64_t*>(
        std::align(32, list.wide * 4 * sizeof(std::uint64_t), at, space));
  }
  std::fill(list.keys, list.keys + list.wide * 4, kEmptyKey);
  // Until the list is full, candidates beyond the caller's bound on the k-th distance are
  // passed over: when the bound holds they are not among the k nearest, and when it does not,
  // fewer than k candidates pass, the list never fills and the query is not resolved.
  if (max_dist2 >= 0.0f && max_dist2 < std::numeric_limits<float>::max()) {
    list.worst = Key(max_dist2, 0xffffffffu) + 1;
  }
  // The cells [first_cell, last_cell], one contiguous run of entries.
  auto scan = [&](std::size_t first_cell, std::size_t last_cell) {
    const std::uint32_t begin = start_[first_cell], end = start_[last_cell + 1];
#if defined(SCANCLEAN_GRID_KNN_WIDE)
    if (wide_scan) {
      Scan8(xs_.data(), ys_.data(), zs_.data(), ids_.data(), begin, end, query, &list);
      return;
    }
#endif
#if defined(__SSE2__)
    Scan4(xs_.data(), ys_.data(), zs_.data(), ids_.data(), begin, end, query, &list);
#else
    ScanScalar(xs_.data(), ys_.data(), zs_.data(), ids_.data(), begin, end, query, &list);
#endif
  };
  auto emit = [&] {
    out->resize(list.count);
    for (std::size_t i = 0; i < list.count; ++i) {
      const std::uint64_t key = list.keys[i];
      (*out)[i] = Neighbor{static_cast<Slot>(key & 0xffffffffu),
                           std::bit_cast<float>(static_cast<std::uint32_t>(key >> 32))};
    }
    return true;
  };
  const double inf = std::numeric_limits<double>::infinity();
  // Squared gap between the query and the slab of cells `i` along axis `a` (0 inside),
  // shrunk by the margin so that rounding never skips a cell that holds a candidate.
  auto gap2 = [&](int a, int i) {
    const float lo = lo_[a] + static_cast<float>(i) * cell_;
    const float hi = lo + cell_;
    const float g = std::max({lo - query[a], query[a] - hi, 0.0f});
    const float shrunk = std::max(0.0f, g - margin_);
    return shrunk * shrunk;
  };
  const int rings = std::min(max_ring, std::max({dims_[0], dims_[1], dims_[2]}));
  for (int r = 0; r <= rings; ++r) {
    for (int dz = std::max(-r, -c[2]); dz <= std::min(r, dims_[2] - 1 - c[2]); ++dz) {
      const int z = c[2] + dz;
      const float z2 = gap2(2, z);
      for (int dy = std::max(-r, -c[1]); dy <= std::min(r, dims_[1] - 1 - c[1]); ++dy) {
        const int y = c[1] + dy;
        // Once the list is full, a row of cells whose slab lies beyond the k-th distance is
        // skipped: none of its points can enter or tie the list.
        if (list.Bounded() && z2 + gap2(1, y) > list.WorstDist2()) continue;
        if (std::abs(dz) == r || std::abs(dy) == r) {
          const int x0 = std::max(0, c[0] - r);
          const int x1 = std::min(dims_[0] - 1, c[0] + r);
          scan(CellIndex(x0, y, z), CellIndex(x1, y, z));  // one contiguous run
        } else {
          if (c[0] - r >= 0) scan(CellIndex(c[0] - r, y, z), CellIndex(c[0] - r, y, z));
          if (c[0] + r < dims_[0]) scan(CellIndex(c[0] + r, y, z), CellIndex(c[0] + r, y, z));
        }
      }
    }
    // Distance from the query to the faces of the scanned block that have cells beyond them.
    double bound = inf;
    for (int a = 0; a < 3; ++a) {
      if (c[a] - r > 0) {
        const float face = lo_[a] + static_cast<float>(c[a] - r) * cell_;
        bound = std::min(bound, static_cast<double>(query[a]) - face);
      }
      if (c[a] + r + 1 < dims_[a]) {
        const float face = lo_[a] + static_cast<float>(c[a] + r + 1) * cell_;
        bound = std::min(bound, static_cast<double>(face) - query[a]);
      }
    }
    // Every cell scanned: the list is complete, unless the caller's bound was too small.
    if (bound == inf) return list.count == cap ? emit() : false;
    if (list.count < cap) continue;
    const double b = bound - static_cast<double>(margin_);
    if (b > 0.0 && static_cast<double>(list.WorstDist2()) < b * b * (1.0 - kBoundSlack)) {
      return emit();
    }
  }
  return false;
}

}  // namespace scanclean
