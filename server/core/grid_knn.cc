#include "server/core/grid_knn.h"

#include <algorithm>
#include <bit>
#include <cfloat>
#include <cmath>
#include <limits>

#include <Eigen/Geometry>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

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

}  // namespace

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
    c[a] = t <= 0.0f ? 0 : t >= static_cast<float>(dims_[a] - 1) ? dims_[a] - 1 : static_cast<int>(t);
  }
  const std::size_t cap = std::min<std::size_t>(static_cast<std::size_t>(k), ids_.size());
  // The list as keys, ascending; `worst` is the last key once the list is full.
  constexpr std::size_t kStackKeys = 64;
  std::uint64_t stack_keys[kStackKeys];
  std::vector<std::uint64_t> heap_keys;
  std::uint64_t* keys = stack_keys;
  if (cap > kStackKeys) {
    heap_keys.resize(cap);
    keys = heap_keys.data();
  }
  std::size_t count = 0;
  // Until the list is full, candidates beyond the caller's bound on the k-th distance are
  // passed over: when the bound holds they are not among the k nearest, and when it does not,
  // fewer than k candidates pass, the list never fills and the query is not resolved.
  std::uint64_t worst = ~std::uint64_t{0};
  if (max_dist2 >= 0.0f && max_dist2 < std::numeric_limits<float>::max()) {
    worst = Key(max_dist2, 0xffffffffu) + 1;
  }
  auto worst_dist2 = [&] { return std::bit_cast<float>(static_cast<std::uint32_t>(worst >> 32)); };
  auto insert = [&](float dist2, Slot id) {
    const std::uint64_t key = Key(dist2, id);
    if (key >= worst) return;
    std::size_t i = count < cap ? count++ : cap - 1;
    while (i > 0 && key < keys[i - 1]) {
      keys[i] = keys[i - 1];
      --i;
    }
    keys[i] = key;
    if (count == cap) worst = keys[cap - 1];
  };
#if defined(__SSE2__)
  // Four candidates at a time: their squared distances (the same float operations in the same
  // order as SquaredDistance, so the same bits), and only those not beyond the list's last distance go
  // on to the exact key test. Most candidates of a dense query fail the first test.
  const __m128 qx = _mm_set1_ps(query.x());
  const __m128 qy = _mm_set1_ps(query.y());
  const __m128 qz = _mm_set1_ps(query.z());
  auto scan = [&](std::size_t first_cell, std::size_t last_cell) {
    const std::uint32_t end = start_[last_cell + 1];
    for (std::uint32_t e = start_[first_cell]; e < end; e += 4) {
      const __m128 dx = _mm_sub_ps(qx, _mm_loadu_ps(xs_.data() + e));
      const __m128 dy = _mm_sub_ps(qy, _mm_loadu_ps(ys_.data() + e));
      const __m128 dz = _mm_sub_ps(qz, _mm_loadu_ps(zs_.data() + e));
      const __m128 d2 = _mm_add_ps(_mm_add_ps(_mm_mul_ps(dx, dx), _mm_mul_ps(dy, dy)),
                                   _mm_mul_ps(dz, dz));
      const float limit = worst == ~std::uint64_t{0}
                              ? std::numeric_limits<float>::infinity()
                              : worst_dist2();
      int mask = _mm_movemask_ps(_mm_cmple_ps(d2, _mm_set1_ps(limit)));
      if (end - e < 4) mask &= (1 << (end - e)) - 1;
      if (mask == 0) continue;
      alignas(16) float lanes[4];
      _mm_store_ps(lanes, d2);
      for (; mask != 0; mask &= mask - 1) {
        const int lane = std::countr_zero(static_cast<unsigned>(mask));
        insert(lanes[lane], ids_[e + static_cast<std::uint32_t>(lane)]);
      }
    }
  };
#else
  auto scan = [&](std::size_t first_cell, std::size_t last_cell) {
    const std::uint32_t end = start_[last_cell + 1];
    for (std::uint32_t e = start_[first_cell]; e < end; ++e) {
      insert(SquaredDistance(query, Eigen::Vector3f(xs_[e], ys_[e], zs_[e])), ids_[e]);
    }
  };
#endif
  auto emit = [&] {
    out->resize(count);
    for (std::size_t i = 0; i < count; ++i) {
      (*out)[i] = Neighbor{static_cast<Slot>(keys[i] & 0xffffffffu),
                           std::bit_cast<float>(static_cast<std::uint32_t>(keys[i] >> 32))};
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
        if (worst != ~std::uint64_t{0} && z2 + gap2(1, y) > worst_dist2()) continue;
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
    if (bound == inf) return count == cap ? emit() : false;
    if (count < cap) continue;
    const double b = bound - static_cast<double>(margin_);
    if (b > 0.0 && static_cast<double>(worst_dist2()) < b * b * (1.0 - kBoundSlack)) {
      return emit();
    }
  }
  return false;
}

}  // namespace scanclean
