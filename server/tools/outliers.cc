#include "server/tools/outliers.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <atomic>
#include <bit>
#include <cfloat>
#include <cmath>
#include <iterator>
#include <limits>
#include <numeric>
#include <optional>
#include <utility>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include <tbb/blocked_range.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>
#include <tbb/task_group.h>

#include "absl/strings/str_cat.h"
#include "server/core/grid_knn.h"
#include "server/core/knn_graph.h"
#include "server/core/miniball.h"
#include "server/core/morton.h"
#include "server/core/plane_fit.h"
#include "server/core/radix_sort.h"
#include "server/core/row_fit.h"
#include "server/tools/outlier_select.h"
#include "server/tools/tool_util.h"

namespace scanclean {
namespace {

using row_fit::FitRowsRobust;
using row_fit::kMadToSigma;
using row_fit::kMeanAbsDeviation;
using row_fit::kRoundingUlps;
using row_fit::MedianInPlace;
using row_fit::RobustRowFit;
using row_fit::RowHull;

static_assert(OutlierOptions::kMaxK <= static_cast<int>(row_fit::kMaxRowPoints),
              "a row of k neighbours must fit the robust row fit");

// Points per parallel block; cancellation is polled once per block.
constexpr std::size_t kBlock = 1024;
// Rows longer than this are searched through a slot-sorted copy (binary search) instead of a
// linear scan in the reciprocity check.
constexpr int kLinearScanMaxK = 32;
// The brush path's grid over the points near the scope: cells of this fraction of the session
// grid's cell (about one 16-neighbour row's radius), scanned up to kGridKnnRings rings.
constexpr float kGridKnnCellRatio = 1.0f;
constexpr int kGridKnnRings = 2;
// The brush path's growing searches for rows with no bound stop at this radius (scan units).
constexpr float kWidestSearch = 1e30f;
// Lower bound of the log-spacing spread (a 1e-6 relative spacing change is rounding).
constexpr double kMinLogSigma = 1e-6;

// a / (a + b) for a, b >= 0, with 0/0 = 0 and infinities mapped to the limit.
inline float Ratio(double a, double b) {
  if (!(a > 0.0)) return 0.0f;
  if (std::isinf(a)) return 1.0f;
  const double r = a / (a + b);
  return static_cast<float>(std::clamp(r, 0.0, 1.0));
}

// Plane fit of §5.3.1 (eq. 2-3) with p at the origin of `local` (q - p for q in N_p):
// d = dist(p, H) and dbar = mean_{q in N_p} dist(q, H), each distance below the rounding of
// coordinates of magnitude `magnitude` counted as 0 (docs/tools/outliers.md, degenerate
// neighbourhoods). One function for scope rows and boundary rows, so both give identical bits.
struct PlaneDistances {
  double d = 0.0;
  double dbar = 0.0;
};

PlaneDistances FitPlaneDistances(std::span<const Eigen::Vector3d> local, float magnitude) {
  const double tol = kRoundingUlps * FLT_EPSILON * static_cast<double>(magnitude);
  auto clean = [tol](double x) { return x <= tol ? 0.0 : x; };
  const PlaneFit fit = FitPlane(local);
  PlaneDistances out;
  for (const Eigen::Vector3d& q : local) out.dbar += clean(fit.DistanceToHull(q));
  out.dbar /= static_cast<double>(local.size());
  out.d = clean(fit.DistanceToHull(Eigen::Vector3d::Zero()));
  return out;
}

// Row index meaning "no row" (RowFinder::Find).
constexpr std::uint32_t kNoRow = 0xffffffffu;

// Finds the row of a slot among the scope rows and the rows of the extra (boundary) points,
// and tells whether a row contains a given slot.
class RowFinder {
 public:
  RowFinder(std::size_t slot_count, std::span<const Slot> scope, const KnnGraph& scope_rows,
            std::span<const Slot> extra, const KnnGraph& extra_rows)
      : scope_(scope), scope_rows_(scope_rows), extra_(extra), extra_rows_(extra_rows) {
    const std::size_t rows = scope.size() + extra.size();
    if (rows * 8 >= slot_count) {
      dense_.assign(slot_count, kNoRow);
      for (std::size_t i = 0; i < scope.size(); ++i)
        dense_[scope[i]] = static_cast<std::uint32_t>(i);
      for (std::size_t i = 0; i < extra.size(); ++i) {
        dense_[extra[i]] = static_cast<std::uint32_t>(scope.size() + i);
      }
    }
  }

  // Combined row index (scope rows first, then extra rows), or kNoRow.
  std::uint32_t Find(Slot slot) const {
    if (!dense_.empty()) return slot < dense_.size() ? dense_[slot] : kNoRow;
    auto it = std::lower_bound(scope_.begin(), scope_.end(), slot);
    if (it != scope_.end() && *it == slot) return static_cast<std::uint32_t>(it - scope_.begin());
    it = std::lower_bound(extra_.begin(), extra_.end(), slot);
    if (it != extra_.end() && *it == slot) {
      return static_cast<std::uint32_t>(scope_.size() + (it - extra_.begin()));
    }
    return kNoRow;
  }

  std::span<const Slot> Row(std::uint32_t row) const {
    return row < scope_.size() ? scope_rows_.Neighbors(row)
                               : extra_rows_.Neighbors(row - scope_.size());
  }

 private:
  std::span<const Slot> scope_;
  const KnnGraph& scope_rows_;
  std::span<const Slot> extra_;
  const KnnGraph& extra_rows_;
  std::vector<std::uint32_t> dense_;
};

// Whether `slot` is in `row`, without a branch per entry (four at a time with SSE2).
bool RowContains(std::span<const Slot> row, Slot slot) {
  std::size_t j = 0;
  bool found = false;
#if defined(__SSE2__)
  const __m128i key = _mm_set1_epi32(static_cast<int>(slot));
  __m128i hits = _mm_setzero_si128();
  for (; j + 4 <= row.size(); j += 4) {
    const __m128i four = _mm_loadu_si128(reinterpret_cast<const __m128i*>(row.data() + j));
    hits = _mm_or_si128(hits, _mm_cmpeq_epi32(four, key));
  }
  found = _mm_movemask_epi8(hits) != 0;
#endif
  for (; j < row.size(); ++j) found |= (row[j] == slot);
  return found;
}

// The median of the noise values of sets of rows (each row at most once per set), for many
// small sets over one table of rows. The rows are ranked once by value (ties by row); a set
// keeps a byte per rank, so that adding a row twice is a no-op, and its median comes from a
// bitmap of its distinct ranks by counting set bits (per block of words, then per word)
// instead of by selection (nth_element on the ~80 distinct rows of a consensus pool
// mispredicts most of its comparisons). The median of an even count is the mean of the two
// middle values, in double.
class RankedRowMedian {
 public:
  // `values[r]`: the value of row r.
  explicit RankedRowMedian(std::span<const float> values) {
    const std::size_t n = values.size();
    // Rows sorted by value: (value bits, row) ordered as the values are (they are never
    // negative nor NaN here), ties by row.
    std::vector<std::uint64_t> keys(n);
    for (std::size_t r = 0; r < n; ++r) {
      const float v = values[r] > 0.0f ? values[r] : 0.0f;
      keys[r] = std::uint64_t{std::bit_cast<std::uint32_t>(v)} << 32 | r;
    }
    SortByHighWord(&keys);
    rank_.resize(n);
    value_.resize(n);
    for (std::size_t i = 0; i < n; ++i) {
      const std::size_t r = static_cast<std::size_t>(keys[i] & 0xffffffffu);
      rank_[r] = static_cast<std::uint32_t>(i);
      value_[i] = values[r];
    }
    words_ = (n + 63) / 64;
    // Blocks of about sqrt(words) words, so that both scans stay short.
    block_shift_ = 0;
    while ((std::size_t{1} << (2 * block_shift_)) < words_) ++block_shift_;
  }

  // One set at a time per thread.
  class Set {
   public:
    // `max_adds`: a bound on the Add calls per set.
    Set(const RankedRowMedian& table, std::size_t max_adds)
        : table_(table),
          seen_(table.rank_.size(), 0),
          bits_(table.words_, 0),
          block_count_((table.words_ >> table.block_shift_) + 1, 0),
          distinct_(std::max<std::size_t>(max_adds, 1)) {}

    // Adds row `r` (no-op when present).
    void Add(std::uint32_t r) { AddEach(&r, 1); }

    // Adds `rows[0, count)`, skipping kNoRow entries. Branch-free on "already present" (most
    // rows of a pool recur): a byte per rank tells, and the bitmap over the ranks is set for
    // the distinct ones only, by TakeMedian.
    void AddEach(const std::uint32_t* rows, std::size_t count) {
      const std::uint32_t* rank_of = table_.rank_.data();
      std::uint8_t* seen = seen_.data();
      std::uint32_t* distinct = distinct_.data();
      std::size_t size = size_;
      for (std::size_t i = 0; i < count; ++i) {
        if (rows[i] == kNoRow) continue;
        const std::uint32_t rank = rank_of[rows[i]];
        distinct[size] = rank;
        size += seen[rank] ^ 1u;
        seen[rank] = 1;
      }
      size_ = size;
    }

    // The median of the values of the rows added (0 for none), then empties the set.
    double TakeMedian() {
      double m = 0.0;
      if (size_ > 0) {
        const int shift = 6 + table_.block_shift_;
        for (std::size_t i = 0; i < size_; ++i) {
          const std::uint32_t rank = distinct_[i];
          bits_[rank >> 6] |= std::uint64_t{1} << (rank & 63);
          ++block_count_[rank >> shift];
        }
        const std::size_t mid = size_ / 2;
        const double upper = table_.value_[Select(mid)];
        m = size_ % 2 != 0 ? upper
                           : 0.5 * (upper + static_cast<double>(table_.value_[Select(mid - 1)]));
        for (std::size_t i = 0; i < size_; ++i) {
          seen_[distinct_[i]] = 0;
          bits_[distinct_[i] >> 6] = 0;
        }
        std::fill(block_count_.begin(), block_count_.end(), 0u);
      }
      size_ = 0;
      return m;
    }

   private:
    // The rank of the `index`-th smallest (0-based) rank in the set (index < size_).
    std::uint32_t Select(std::size_t index) const {
      std::size_t block = 0;
      while (index >= block_count_[block]) index -= block_count_[block++];
      std::size_t w = block << table_.block_shift_;
      for (;; ++w) {
        const std::size_t c = static_cast<std::size_t>(std::popcount(bits_[w]));
        if (index < c) break;
        index -= c;
      }
      std::uint64_t word = bits_[w];
      for (; index > 0; --index) word &= word - 1;
      return static_cast<std::uint32_t>(w * 64 + static_cast<std::size_t>(std::countr_zero(word)));
    }

    const RankedRowMedian& table_;
    std::vector<std::uint8_t> seen_;  // per rank: 1 when in the set
    std::vector<std::uint64_t> bits_;
    std::vector<std::uint32_t> block_count_;
    std::vector<std::uint32_t> distinct_;  // the ranks in the set (room for every Add)
    std::size_t size_ = 0;
  };

 private:
  std::vector<std::uint32_t> rank_;  // per row
  std::vector<float> value_;         // per rank
  std::size_t words_ = 0;
  int block_shift_ = 0;
};

// Robust statistics of the finite entries of `values`: median and spread (see the header).
void RobustLocationScale(std::vector<double> values, double* median, double* sigma) {
  const std::size_t n = values.size();
  if (n == 0) {
    *median = 0.0;
    *sigma = kMinLogSigma;
    return;
  }
  auto median_of = [](std::vector<double>& v) {
    const std::size_t mid = v.size() / 2;
    std::nth_element(v.begin(), v.begin() + mid, v.end());
    double m = v[mid];
    if (v.size() % 2 == 0) {
      m = 0.5 * (m + *std::max_element(v.begin(), v.begin() + mid));
    }
    return m;
  };
  const double med = median_of(values);
  double abs_sum = 0.0;
  for (double& v : values) {
    v = std::abs(v - med);
    abs_sum += v;
  }
  double s = kMadToSigma * median_of(values);
  if (!(s >= kMinLogSigma)) {
    // More than half the points share one spacing (a regular grid): fall back on the mean
    // absolute deviation, which is consistent with sigma for a normal distribution.
    s = std::max(abs_sum / static_cast<double>(n) / kMeanAbsDeviation, kMinLogSigma);
  }
  *median = med;
  *sigma = s;
}

// The rows in Morton (Z-curve) order of their positions (10 bits per axis over the rows' box,
// ties by row), so that consecutive points share most neighbours and their positions and
// graph rows stay in cache. Only changes the order of work, never a result.
std::vector<std::uint32_t> SpatialOrder(std::span<const Eigen::Vector3f> positions,
                                        std::span<const Slot> slots) {
  Eigen::AlignedBox3f box;
  for (Slot s : slots) {
    if (positions[s].allFinite()) box.extend(positions[s]);
  }
  std::vector<std::uint64_t> keys(slots.size());
  const Eigen::Vector3f lo = box.isEmpty() ? Eigen::Vector3f::Zero() : box.min();
  const float extent = box.isEmpty() ? 0.0f : box.sizes().maxCoeff();
  constexpr float kCells = 1023.0f;
  const float scale = extent > 0.0f ? kCells / extent : 0.0f;
  tbb::parallel_for(
      tbb::blocked_range<std::size_t>(0, slots.size(), 1 << 14),
      [&](const tbb::blocked_range<std::size_t>& range) {
        for (std::size_t i = range.begin(); i != range.end(); ++i) {
          const Eigen::Vector3f& p = positions[slots[i]];
          std::uint64_t code = std::uint64_t{1} << 30;  // non-finite: last
          if (p.allFinite()) {
            const Eigen::Vector3f q = ((p - lo) * scale).cwiseMax(0.0f).cwiseMin(kCells);
            code = MortonCode(static_cast<std::uint64_t>(q.x()), static_cast<std::uint64_t>(q.y()),
                              static_cast<std::uint64_t>(q.z()));
          }
          keys[i] = code << 32 | i;
        }
      });
  SortByHighWord(&keys);
  std::vector<std::uint32_t> order(slots.size());
  for (std::size_t i = 0; i < keys.size(); ++i) {
    order[i] = static_cast<std::uint32_t>(keys[i] & 0xffffffffu);
  }
  return order;
}

// The largest neighbour distance over the rows of `graph` whose query point is finite, or
// +inf when such a row is shorter than k (see OutlierScores::reach).
float GraphReach(const KnnGraph& graph, std::span<const Eigen::Vector3f> positions) {
  float max_dist2 = 0.0f;
  for (std::size_t r = 0; r < graph.size(); ++r) {
    const int count = graph.Count(r);
    if (count < graph.k()) {
      if (positions[graph.query_slot(r)].allFinite()) return std::numeric_limits<float>::infinity();
      continue;
    }
    max_dist2 = std::max(max_dist2, graph.Dist2(r)[static_cast<std::size_t>(count) - 1]);
  }
  return std::sqrt(max_dist2);
}

}  // namespace

namespace {

// The four criteria of the scope points `result->slots` (ascending; columns already sized) from
// their rows (`rows` row i for slot i) and the rows of their neighbours outside the scope
// (`extra`, ascending; `extra_rows` row j for extra[j]), every slot indexing `positions`.
// Sets the columns and the reach. One body for the graph build and the brush path's rows,
// so that equal rows give identical bits. Runs in `arena` (the caller's threads). `order`:
// the scope points in spatial order (SpatialOrder) when the caller has it, else empty.
absl::Status ScoreRows(std::span<const Eigen::Vector3f> positions, const KnnGraph& rows,
                       std::span<const Slot> extra, const KnnGraph& extra_rows,
                       const OutlierOptions& options, const Interrupter* interrupter,
                       tbb::task_arena& arena, std::span<const std::uint32_t> order,
                       OutlierScores* result) {
  OutlierScores& scores = *result;
  const std::size_t n = scores.slots.size();
  // A scope row reaches R0 from the scope; a boundary row (first ring) R1 from a point within
  // R0 of it. The consensus scale also reads the rows of the members of the first ring's rows
  // (second ring, within R0 + R1, rows reaching at most max(R0, R1)).
  const float scope_reach = GraphReach(rows, positions);
  const float boundary_reach = extra.empty() ? 0.0f : GraphReach(extra_rows, positions);
  scores.reach = scope_reach + boundary_reach;
  if (options.plane_scale == OutlierPlaneScale::kConsensus && !extra.empty()) {
    scores.reach += std::max(scope_reach, boundary_reach);
  }
  const RowFinder finder(positions.size(), scores.slots, rows, extra, extra_rows);
  // Blocks of at most kBlock points, smaller for a small scope so that both cores stay busy
  // to the end (each point is scored on its own: the blocks never change a result).
  const std::size_t block = std::clamp<std::size_t>(n / 64, 64, kBlock);

  // With long rows, a slot-sorted copy of every row makes "p in N_q" a binary search.
  const int k = options.k;
  std::vector<Slot> sorted_rows;
  const bool use_sorted = k > kLinearScanMaxK;
  const std::size_t total_rows = n + extra.size();

  std::vector<double> log_spacing(n, std::numeric_limits<double>::quiet_NaN());
  // Plane fit distances per row (scope rows, then boundary rows) for the neighbourhood and
  // consensus scales; the consensus scale also keeps every row's fitted hull (scan
  // coordinates) and uses the robust noise estimate as the row's dbar.
  const bool pooled_plane = options.plane_scale != OutlierPlaneScale::kLocal;
  const bool consensus = options.plane_scale == OutlierPlaneScale::kConsensus;
  std::vector<double> plane_d, plane_dbar;
  std::vector<RowHull> plane_hull;
  if (pooled_plane) {
    plane_d.assign(n, 0.0);
    plane_dbar.assign(total_rows, 0.0);
  }
  if (consensus) plane_hull.assign(total_rows, RowHull());
  // The consensus scale's rows of every row's members (kNoRow where a member has none), found
  // once (by the scoring loops) instead of once per appearance in a neighbour's row.
  std::vector<std::uint32_t> member_rows;
  if (consensus) member_rows.assign(total_rows * static_cast<std::size_t>(k), kNoRow);
  // Statistical criterion: log mean spacing against the scope's robust distribution (once
  // every row's spacing is known; runs beside the plane scale's pooling).
  auto score_statistical = [&] {
    std::vector<double> finite_logs;
    finite_logs.reserve(n);
    for (double v : log_spacing) {
      if (std::isfinite(v)) finite_logs.push_back(v);
    }
    double median = 0.0, sigma = kMinLogSigma;
    RobustLocationScale(std::move(finite_logs), &median, &sigma);
    const double unit = kMeanAbsDeviation * sigma;
    for (std::size_t i = 0; i < n; ++i) {
      const double v = log_spacing[i];
      if (!std::isfinite(v)) continue;  // keeps 1 (non-finite p) or 0 (no neighbours)
      const double s = std::max(0.0, (v - median) / unit);
      scores.statistical[i] = static_cast<float>(s / (1.0 + s));
    }
  };
  std::vector<std::uint32_t> own_order;
  if (order.size() != n) {
    own_order = SpatialOrder(positions, scores.slots);
    order = own_order;
  }
  std::atomic<bool> cancelled{false};
  arena.execute([&] {
    if (use_sorted) {
      sorted_rows.assign(total_rows * static_cast<std::size_t>(k), kNoSlot);
      tbb::parallel_for(tbb::blocked_range<std::size_t>(0, total_rows, kBlock),
                        [&](const tbb::blocked_range<std::size_t>& range) {
                          for (std::size_t r = range.begin(); r != range.end(); ++r) {
                            const std::span<const Slot> row =
                                finder.Row(static_cast<std::uint32_t>(r));
                            Slot* out = sorted_rows.data() + r * static_cast<std::size_t>(k);
                            std::copy(row.begin(), row.end(), out);
                            std::sort(out, out + row.size());
                          }
                        });
    }
    auto row_contains = [&](std::uint32_t r, Slot slot) {
      if (!use_sorted) return RowContains(finder.Row(r), slot);
      const std::size_t count = finder.Row(r).size();
      const Slot* begin = sorted_rows.data() + static_cast<std::size_t>(r) * k;
      return std::binary_search(begin, begin + count, slot);
    };

    // Row o's point (`origin`), the points of its neighbourhood relative to it (`local`) and
    // the largest coordinate magnitude among them, for the plane fits and the miniball. Scope rows
    // (o < n, in spatial order) also get their log spacing, boundary rows (o >= n: the neighbours
    // outside the scope, fitted as if scored) their members' rows for the consensus scale.
    // False when the row has nothing to fit: no neighbours or a non-finite point (a scope
    // row's scores are then already set).
    auto prepare_row = [&](std::size_t o, Eigen::Vector3d* origin,
                           std::vector<Eigen::Vector3d>* local, float* magnitude_out) {
      local->clear();
      if (o >= n) {
        const Eigen::Vector3f& pf = positions[extra[o - n]];
        const std::span<const Slot> neighbors = extra_rows.Neighbors(o - n);
        if (consensus) {
          std::uint32_t* members = member_rows.data() + o * static_cast<std::size_t>(k);
          for (std::size_t j = 0; j < neighbors.size(); ++j) {
            members[j] = finder.Find(neighbors[j]);
          }
        }
        if (neighbors.empty() || !pf.allFinite()) return false;
        const Eigen::Vector3d p = pf.cast<double>();
        float magnitude = pf.cwiseAbs().maxCoeff();
        for (Slot q : neighbors) {
          magnitude = std::max(magnitude, positions[q].cwiseAbs().maxCoeff());
          local->push_back(positions[q].cast<double>() - p);
        }
        *origin = p;
        *magnitude_out = magnitude;
        return true;
      }
      const std::size_t i = order[o];
      const Eigen::Vector3f& pf = positions[scores.slots[i]];
      if (!pf.allFinite()) {
        scores.plane[i] = scores.miniball[i] = scores.reciprocity[i] = 1.0f;
        scores.statistical[i] = 1.0f;
        return false;
      }
      const std::span<const Slot> neighbors = rows.Neighbors(i);
      const std::span<const float> dist2 = rows.Dist2(i);
      const std::size_t count = neighbors.size();
      if (count == 0) return false;  // no evidence: every criterion 0
      const Eigen::Vector3d p = pf.cast<double>();
      double spacing = 0.0;
      float magnitude = pf.cwiseAbs().maxCoeff();
      for (std::size_t j = 0; j < count; ++j) {
        const Eigen::Vector3f& q = positions[neighbors[j]];
        magnitude = std::max(magnitude, q.cwiseAbs().maxCoeff());
        local->push_back(q.cast<double>() - p);
        spacing += std::sqrt(static_cast<double>(dist2[j]));
      }
      spacing /= static_cast<double>(count);
      log_spacing[i] = std::log(std::max(spacing, static_cast<double>(FLT_MIN)));
      *origin = p;
      *magnitude_out = magnitude;
      return true;
    };
    // The consensus scale's robust fit of row o (its point at `p`).
    auto store_fit = [&](std::size_t o, const Eigen::Vector3d& p, const RobustRowFit& fit) {
      const std::size_t r = o >= n ? o : order[o];
      if (o < n) plane_d[r] = fit.d;
      plane_dbar[r] = fit.noise;
      plane_hull[r] = fit.hull;
      plane_hull[r].centroid += p;
    };
    // The scope row o's criteria but the pooled plane scales' (its fit, when consensus, is
    // stored already).
    auto score_row = [&](std::size_t o, std::span<const Eigen::Vector3d> local, float magnitude,
                         MiniballSolver* solver) {
      const std::size_t i = order[o];
      const Slot slot = scores.slots[i];
      const std::span<const Slot> neighbors = rows.Neighbors(i);
      const std::size_t count = neighbors.size();
      // Distances below the rounding of the float coordinates carry no information: they
      // count as 0 (so that exactly planar, collinear or coincident input is scored as such).
      const double tol = kRoundingUlps * FLT_EPSILON * static_cast<double>(magnitude);
      auto clean = [tol](double x) { return x <= tol ? 0.0 : x; };

      // Plane fit (eq. 2-3); p is the origin of `local`. With the neighbourhood and consensus
      // scales the score is set below, once every row's fit is known.
      if (!consensus) {
        const PlaneDistances plane = FitPlaneDistances(local, magnitude);
        scores.plane[i] = Ratio(plane.d, plane.dbar);
        if (pooled_plane) {
          plane_d[i] = plane.d;
          plane_dbar[i] = plane.dbar;
        }
      }

      // Miniball (eq. 4).
      const EnclosingSphere sphere = solver->Solve(local);
      scores.miniball[i] =
          Ratio(clean(sphere.center.norm()),
                2.0 * clean(sphere.radius) / std::sqrt(static_cast<double>(count)));

      // Reciprocity (eq. 5). The rows of the neighbours are kept for the consensus scale's
      // pools.
      int unidirectional = 0;
      std::uint32_t* members =
          consensus ? member_rows.data() + i * static_cast<std::size_t>(k) : nullptr;
      for (std::size_t j = 0; j < count; ++j) {
        const std::uint32_t r = finder.Find(neighbors[j]);
        if (members != nullptr) members[j] = r;
        if (r == kNoRow || !row_contains(r, slot)) ++unidirectional;
      }
      scores.reciprocity[i] = static_cast<float>(unidirectional) / static_cast<float>(count);
    };

    // The scope rows (in spatial order), then the boundary rows for the pooled plane scales;
    // for the consensus scale kFitBatch rows at a time, so that their robust fits run together
    // (FitRowsRobust: the same results as one by one).
    constexpr std::size_t kFitBatch = 8;
    const std::size_t fitted_rows = pooled_plane ? total_rows : n;
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, fitted_rows, block),
                      [&](const tbb::blocked_range<std::size_t>& range) {
                        if (cancelled.load(std::memory_order_relaxed)) return;
                        if (WasCancelled(interrupter)) {
                          cancelled.store(true, std::memory_order_relaxed);
                          return;
                        }
                        MiniballSolver solver;
                        std::array<std::vector<Eigen::Vector3d>, kFitBatch> locals;
                        for (auto& local : locals) local.reserve(k);
                        std::array<Eigen::Vector3d, kFitBatch> origins;
                        std::array<float, kFitBatch> magnitudes;
                        std::array<std::size_t, kFitBatch> batch_rows;
                        std::array<std::span<const Eigen::Vector3d>, kFitBatch> fit_rows;
                        std::array<RobustRowFit, kFitBatch> fits;
                        for (std::size_t first = range.begin(); first < range.end();
                             first += kFitBatch) {
                          const std::size_t last = std::min(range.end(), first + kFitBatch);
                          std::size_t m = 0;
                          for (std::size_t o = first; o < last; ++o) {
                            if (!prepare_row(o, &origins[m], &locals[m], &magnitudes[m])) continue;
                            if (o >= n && !consensus) {
                              plane_dbar[o] = FitPlaneDistances(locals[m], magnitudes[m]).dbar;
                              continue;
                            }
                            fit_rows[m] = locals[m];
                            batch_rows[m++] = o;
                          }
                          if (consensus) {
                            FitRowsRobust(std::span(fit_rows).first(m),
                                          std::span(magnitudes).first(m), std::span(fits).first(m));
                            for (std::size_t b = 0; b < m; ++b) {
                              store_fit(batch_rows[b], origins[b], fits[b]);
                            }
                          }
                          for (std::size_t b = 0; b < m; ++b) {
                            if (batch_rows[b] < n)
                              score_row(batch_rows[b], locals[b], magnitudes[b], &solver);
                          }
                        }
                      });
    // The neighbourhood and consensus plane scales, from every row's fit.
    auto score_pooled_plane = [&] {
      // Neighbourhood scale: d / (d + sqrt(dbar_p * median of dbar over p and N_p)).
      // Consensus scale: median over q in {p} u N_p of dist(p, H_q), against the median of the
      // robust dbar of the distinct rows of {p} u N_p u (N_q for q in N_p): the noise of the
      // surface around p from about 80 rows instead of 17, so that where half of p's own
      // neighbourhood is unusual (a thin fin, a crease) the scale still is the surface's.
      std::optional<RankedRowMedian> ranked;
      if (consensus) {
        std::vector<float> noise(total_rows);
        for (std::size_t r = 0; r < total_rows; ++r) noise[r] = static_cast<float>(plane_dbar[r]);
        ranked.emplace(noise);
      }
      tbb::enumerable_thread_specific<std::optional<RankedRowMedian::Set>> pool_sets;
      const std::size_t pooled_max =
          1 + static_cast<std::size_t>(k) * (1 + static_cast<std::size_t>(k));
      tbb::parallel_for(
          tbb::blocked_range<std::size_t>(0, n, block),
          [&](const tbb::blocked_range<std::size_t>& range) {
            std::vector<double> pool, dist;
            std::optional<RankedRowMedian::Set>& pool_set = pool_sets.local();
            if (consensus && !pool_set) pool_set.emplace(*ranked, pooled_max);
            for (std::size_t o = range.begin(); o != range.end(); ++o) {
              const std::size_t i = order[o];  // spatial order: neighbours' rows stay in cache
              const std::span<const Slot> neighbors = rows.Neighbors(i);
              const Eigen::Vector3f& pf = positions[scores.slots[i]];
              if (neighbors.empty() || !pf.allFinite()) continue;
              // The rows of p's neighbours (consensus scale).
              const std::uint32_t* ring1 =
                  consensus ? member_rows.data() + i * static_cast<std::size_t>(k) : nullptr;
              if (consensus) {
                RankedRowMedian::Set& rows_around = *pool_set;
                rows_around.Add(static_cast<std::uint32_t>(i));
                rows_around.AddEach(ring1, neighbors.size());
                for (std::size_t j = 0; j < neighbors.size(); ++j) {
                  const std::uint32_t r = ring1[j];
                  if (r == kNoRow) continue;
                  rows_around.AddEach(member_rows.data() + r * static_cast<std::size_t>(k),
                                      finder.Row(r).size());
                }
              } else {
                pool.assign(1, plane_dbar[i]);
                for (Slot q : neighbors) {
                  const std::uint32_t r = finder.Find(q);
                  if (r != kNoRow) pool.push_back(plane_dbar[r]);
                }
              }
              if (!consensus) {
                const double scale =
                    std::sqrt(plane_dbar[i] * MedianInPlace(std::span<double>(pool)));
                scores.plane[i] = Ratio(plane_d[i], scale);
                continue;
              }
              // Distances to the neighbours' hulls, rounding counted as 0 as in the row fits.
              const Eigen::Vector3d p = pf.cast<double>();
              float magnitude = pf.cwiseAbs().maxCoeff();
              for (Slot q : neighbors) {
                magnitude = std::max(magnitude, positions[q].cwiseAbs().maxCoeff());
              }
              const double tol = kRoundingUlps * FLT_EPSILON * static_cast<double>(magnitude);
              dist.assign(1, plane_d[i]);
              for (std::size_t j = 0; j < neighbors.size(); ++j) {
                const std::uint32_t r = ring1[j];
                if (r == kNoRow) continue;
                const double x = plane_hull[r].Distance(p);
                dist.push_back(x <= tol ? 0.0 : x);
              }
              scores.plane[i] =
                  Ratio(MedianInPlace(std::span<double>(dist)), pool_set->TakeMedian());
            }
          });
    };
    if (cancelled.load()) return;
    ReportProgress(interrupter, "outliers", 0.8);  // reports may come from any thread
    tbb::task_group beside;
    beside.run(score_statistical);
    if (pooled_plane) score_pooled_plane();
    beside.wait();
  });
  if (cancelled.load() || WasCancelled(interrupter)) {
    return absl::CancelledError("outlier classification cancelled");
  }
  ReportProgress(interrupter, "outliers", 1.0);
  return absl::OkStatus();
}

// The classification with neighbours drawn from every live point of `points` (options valid).
absl::StatusOr<OutlierScores> ClassifyOver(const PointSet& points,
                                           std::span<const Slot> scope_slots,
                                           const OutlierOptions& options,
                                           const Interrupter* interrupter) {
  OutlierScores scores;
  scores.k = options.k;
  scores.skip = options.skip;
  scores.plane_scale = options.plane_scale;
  scores.slots = LiveSortedSlots(points, scope_slots);
  const std::size_t n = scores.slots.size();
  scores.ids.resize(n);
  for (std::size_t i = 0; i < n; ++i) scores.ids[i] = points.id(scores.slots[i]);
  scores.plane.assign(n, 0.0f);
  scores.miniball.assign(n, 0.0f);
  scores.reciprocity.assign(n, 0.0f);
  scores.statistical.assign(n, 0.0f);
  if (n == 0) return scores;

  KnnGraphOptions graph_options;
  graph_options.k = options.k;
  graph_options.skip = options.skip;
  graph_options.threads = options.threads;
  absl::StatusOr<KnnGraph> graph = BuildKnnGraph(points, scores.slots, graph_options, interrupter);
  if (!graph.ok()) return graph.status();
  ReportProgress(interrupter, "outliers", 0.4);

  // Reciprocity needs N_q for neighbours q outside the scope (brush-confined classification):
  // their rows come from a second graph over exactly those points.
  std::vector<Slot> extra;
  if (n < points.size()) {
    std::vector<bool> in_scope;
    if (n * 8 >= points.slot_count()) {
      in_scope.assign(points.slot_count(), false);
      for (Slot s : scores.slots) in_scope[s] = true;
    }
    for (std::size_t i = 0; i < n; ++i) {
      for (Slot q : graph->Neighbors(i)) {
        const bool inside = in_scope.empty()
                                ? std::binary_search(scores.slots.begin(), scores.slots.end(), q)
                                : static_cast<bool>(in_scope[q]);
        if (!inside) extra.push_back(q);
      }
    }
    std::sort(extra.begin(), extra.end());
    extra.erase(std::unique(extra.begin(), extra.end()), extra.end());
  }
  KnnGraph extra_graph;
  if (!extra.empty()) {
    absl::StatusOr<KnnGraph> g = BuildKnnGraph(points, extra, graph_options, interrupter);
    if (!g.ok()) return g.status();
    extra_graph = std::move(*g);
  }
  // The consensus scale pools the noise of the neighbours' rows' members as well: the members
  // of the boundary rows outside the scope and the boundary need rows too: the boundary then
  // holds both rings.
  if (!extra.empty() && options.plane_scale == OutlierPlaneScale::kConsensus) {
    std::vector<Slot> second;
    for (std::size_t j = 0; j < extra.size(); ++j) {
      for (Slot q : extra_graph.Neighbors(j)) {
        if (!std::binary_search(scores.slots.begin(), scores.slots.end(), q) &&
            !std::binary_search(extra.begin(), extra.end(), q)) {
          second.push_back(q);
        }
      }
    }
    if (!second.empty()) {
      std::sort(second.begin(), second.end());
      second.erase(std::unique(second.begin(), second.end()), second.end());
      absl::StatusOr<KnnGraph> g = BuildKnnGraph(points, second, graph_options, interrupter);
      if (!g.ok()) return g.status();
      std::vector<Slot> both;
      both.reserve(extra.size() + second.size());
      std::merge(extra.begin(), extra.end(), second.begin(), second.end(),
                 std::back_inserter(both));
      KnnGraph merged(options.k, options.skip, both.size());
      for (std::size_t b = 0, i = 0, j = 0; b < both.size(); ++b) {
        if (i < extra.size() && extra[i] == both[b]) {
          merged.CopyRow(b, extra_graph, i++);
        } else {
          merged.CopyRow(b, *g, j++);
        }
      }
      extra.swap(both);
      extra_graph = std::move(merged);
    }
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");
  tbb::task_arena arena(ResolveThreads(options.threads));
  if (absl::Status status = ScoreRows(points.positions(), *graph, extra, extra_graph, options,
                                      interrupter, arena, {}, &scores);
      !status.ok()) {
    return status;
  }
  return scores;
}

// Sorts `slots` ascending and drops repeats: through a bitmap over their range when it is
// at most 64 slots per entry (one pass setting bits, one scanning words), else by sorting.
void SortUniqueSlots(std::vector<Slot>* slots) {
  if (slots->empty()) return;
  const auto [lo_it, hi_it] = std::minmax_element(slots->begin(), slots->end());
  const Slot lo = *lo_it;
  const std::uint64_t range = std::uint64_t{*hi_it} - lo + 1;
  if (range > 64 * std::uint64_t{slots->size()} + 4096) {
    std::sort(slots->begin(), slots->end());
    slots->erase(std::unique(slots->begin(), slots->end()), slots->end());
    return;
  }
  std::vector<std::uint64_t> bits(static_cast<std::size_t>((range + 63) / 64), 0);
  for (Slot s : *slots) bits[(s - lo) >> 6] |= std::uint64_t{1} << ((s - lo) & 63);
  slots->clear();
  for (std::size_t w = 0; w < bits.size(); ++w) {
    for (std::uint64_t word = bits[w]; word != 0; word &= word - 1) {
      const std::size_t bit = static_cast<std::size_t>(std::countr_zero(word));
      slots->push_back(lo + static_cast<Slot>(w * 64 + bit));
    }
  }
}

// Grows a distance `r` from a point of coordinate magnitude up to `magnitude` by the rounding
// of float distance computations, so that every point whose computed distance is at most `r`
// lies within the returned radius (and within the radius of any other rounding of it).
inline float SafeRadius(float r, float magnitude) {
  return r * (1.0f + 1e-5f) + 16.0f * FLT_EPSILON * (magnitude + r);
}

bool BallInBox(const Eigen::Vector3f& c, float r, const Eigen::AlignedBox3f& box) {
  return (c.array() - r >= box.min().array()).all() && (c.array() + r <= box.max().array()).all();
}

// A scope much smaller than the set is classified from rows found over the points near it, so
// that the kNN tree covers those instead of the whole session (a brush of 10k points in a
// session of millions), and the result is exactly ClassifyOver's over the whole set.
//
// Why. A row over a subset C is the whole set's row whenever C holds every point of the set
// within the row's (l+k)-th distance over C (distances over a subset are never shorter), and
// KdIndex::Knn breaks ties by slot whatever the tree. The rows needed are those of the scope
// points and of their neighbours outside the scope. C0 = the points in the scope's bounds
// grown by a margin of a few rows' radii; one query per needed row over C0 gives its l+k+1
// nearest there, whose last distance bounds the true row. When that ball lies in the box,
// the C0 list is the row. Otherwise the session grid answers the row within that ball
// (nearest cells first; distances computed as the tree computes them, ties by slot). Every
// list is then the whole set's list, ties included, and each point is queried once. A
// scattered outlier, whose row reaches far, costs a search of its own ball instead of
// growing C0 around the whole scope, and only its row's members join the work. The rows of
// the rows' members outside the scope (and, for the consensus scale, of their rows' members)
// are found the same way, over the same C0.
// Work is numbered over C (C0 and the completed rows' members outside it, ascending slots):
// the numbering keeps the slot order, so ties break as over the whole set, and the row
// lookups are dense arrays.
// Returns nullopt when the whole set should be used (too large a scope, too few points).
std::optional<absl::StatusOr<OutlierScores>> ClassifyNearScope(const PointView& view,
                                                               std::span<const Slot> scope_slots,
                                                               const OutlierOptions& options,
                                                               const Interrupter* interrupter) {
  const PointSet& points = view.points;
  if (view.grid.size() != points.size() || points.size() < 4096) return std::nullopt;
  const std::vector<Slot> scope = LiveSortedSlots(points, scope_slots);
  if (scope.empty() || scope.size() * 4 > points.size()) return std::nullopt;
  const auto positions = points.positions();
  Eigen::AlignedBox3f bounds;
  for (Slot s : scope) {
    if (positions[s].allFinite()) bounds.extend(positions[s]);
  }
  if (bounds.isEmpty()) return std::nullopt;
  const float magnitude =
      std::max(bounds.min().cwiseAbs().maxCoeff(), bounds.max().cwiseAbs().maxCoeff());
  // l + k neighbours plus the query point itself (when it is in C0): the last of them bounds
  // the (l+k)-th distance. A grid cell holds a few tens of surface points, so a surface row
  // of 16 neighbours spans about one cell (longer rows grow as the square root of their
  // length); a margin of two keeps the rows of the points just outside the scope inside the
  // box as well, and only far-reaching rows fetch.
  const int wanted = options.k + options.skip + 1;
  const std::size_t stride = static_cast<std::size_t>(wanted);
  const float margin =
      2.0f * view.grid.cell_size() * std::sqrt(std::max(1.0f, static_cast<float>(wanted) / 17.0f));
  const Eigen::AlignedBox3f box((bounds.min().array() - margin).matrix(),
                                (bounds.max().array() + margin).matrix());
  std::vector<Slot> near;  // C0, ascending slots
  view.grid.ForEachInBox(points, box, [&](Slot slot) { near.push_back(slot); });
  for (Slot s : scope) {
    if (!positions[s].allFinite()) near.push_back(s);  // the finite ones are in the box
  }
  SortUniqueSlots(&near);
  if (near.size() * 2 > points.size()) return std::nullopt;
  std::vector<Eigen::Vector3f> near_positions(near.size());
  for (std::size_t i = 0; i < near.size(); ++i) near_positions[i] = positions[near[i]];
  // Rows are answered by a grid over C0 (exactly the tree's lists, see GridKnn): within a
  // couple of rings for surface points, with every ring allowed for the few far-reaching rows
  // (scattered outliers) and queries off C0.
  GridKnn grid_knn;
  grid_knn.Build(near_positions, kGridKnnCellRatio * view.grid.cell_size() *
                                     std::sqrt(std::max(1.0f, static_cast<float>(wanted) / 17.0f)));
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");

  // What each point of C0 is for the collection of the rings (both lists are sorted).
  constexpr std::uint8_t kInScope = 1, kInFirstRing = 2;
  std::vector<std::uint8_t> c0_role(near.size(), 0);
  for (std::size_t i = 0, j = 0; i < scope.size(); ++i) {
    while (near[j] != scope[i]) ++j;
    c0_role[j] = kInScope;
  }
  tbb::task_arena arena(ResolveThreads(options.threads));
  // The l+k+1 nearest over C0 of each query, `stride` per query (none for a non-finite one),
  // and the radius within which the query's row must be completed over the session (0 when
  // the C0 list is the row): when the bound's ball leaves the box, the ball holds at least
  // the l+k+1 points of the C0 list, so the nearest l+k+1 session points within it (found on
  // the session grid, nearest cells first, squared distances as the tree computes them, ties
  // by slot) are the whole set's row.
  struct Nearest {
    std::size_t stride = 0;
    std::vector<Neighbor> found;
    std::vector<std::uint16_t> count;
    std::vector<float> complete_within;
    std::vector<std::uint32_t> order;  // the queries in spatial order
    std::span<const Neighbor> Of(std::size_t i) const {
      return {found.data() + i * stride, count[i]};
    }
  };
  // `marks`, when given, gets a 1 for every C0 point of role 0 in a row that needs no
  // completion (the rows' members outside the scope and the rings found so far).
  // Queries run in Morton order of their positions, so that consecutive ones visit the same
  // cells (the order of work only, never a result).
  auto nearest_in_c0 = [&](const std::vector<Slot>& queries, Nearest* out,
                           std::vector<std::uint8_t>* marks) {
    out->stride = stride;
    out->found.assign(queries.size() * stride, Neighbor{});
    out->count.assign(queries.size(), 0);
    out->complete_within.assign(queries.size(), 0.0f);
    arena.execute([&] {
      out->order = SpatialOrder(positions, queries);
      const std::vector<std::uint32_t>& order = out->order;
      tbb::parallel_for(
          tbb::blocked_range<std::size_t>(0, queries.size(), 256),
          [&](const tbb::blocked_range<std::size_t>& range) {
            std::vector<Neighbor> found;
            found.reserve(stride);
            // The previous query's list bounds this one's last distance by
            // |p - previous| + its last distance (consecutive queries are close).
            Eigen::Vector3f previous = Eigen::Vector3f::Zero();
            float previous_reach = -1.0f;
            for (std::size_t o = range.begin(); o != range.end(); ++o) {
              const std::size_t i = order[o];
              const Eigen::Vector3f& p = positions[queries[i]];
              if (!p.allFinite()) continue;  // no row
              float bound = std::numeric_limits<float>::infinity();
              if (previous_reach >= 0.0f) {
                const double r =
                    (static_cast<double>(previous_reach) + (p - previous).cast<double>().norm()) *
                        (1.0 + 1e-4) +
                    1e-6 * static_cast<double>(magnitude);
                bound = static_cast<float>(r * r);
              }
              previous_reach = -1.0f;
              if (!grid_knn.Knn(p, wanted, kGridKnnRings, &found, bound)) {
                grid_knn.Knn(p, wanted, GridKnn::kAllRings, &found);
              } else if (found.size() == stride) {
                previous = p;
                previous_reach = std::sqrt(found.back().dist2);
              }
              std::copy(found.begin(), found.end(),
                        out->found.begin() + static_cast<std::ptrdiff_t>(i * stride));
              out->count[i] = static_cast<std::uint16_t>(found.size());
              if (found.empty()) continue;
              if (found.size() < stride) {
                // C0 holds fewer points than a row (a brush around a lone
                // outlier): the row is searched for over the session.
                out->complete_within[i] = std::numeric_limits<float>::infinity();
                continue;
              }
              const float safe = SafeRadius(std::sqrt(found.back().dist2),
                                            std::max(magnitude, p.cwiseAbs().maxCoeff()));
              if (!BallInBox(p, safe, box)) {
                out->complete_within[i] = safe;
              } else if (marks != nullptr) {
                for (const Neighbor& nb : found) {
                  if (c0_role[nb.slot] == 0) {
                    std::atomic_ref<std::uint8_t>((*marks)[nb.slot])
                        .store(1, std::memory_order_relaxed);
                  }
                }
              }
            }
          });
    });
  };
  // The rows whose C0 list is not known to be the whole set's (their ball leaves the box and
  // the session has points there), completed over the session: per query the index of its
  // completed row (kNoRow for none), the rows in global slots.
  struct Completed {
    std::vector<std::uint32_t> index;
    std::vector<std::vector<Neighbor>> rows;
    const std::vector<Neighbor>* Of(std::size_t i) const {
      return index[i] == kNoRow ? nullptr : &rows[index[i]];
    }
  };
  std::vector<Slot> fetched;  // members of completed rows outside the box
  // Completes the rows of `queries` (C0 lists `near_c0`) that need it, in parallel, and
  // appends their members (global slots) to `members` when given.
  auto complete_all = [&](const std::vector<Slot>& queries, const Nearest& near_c0,
                          Completed* completed, std::vector<Slot>* members) {
    completed->index.assign(queries.size(), kNoRow);
    std::vector<std::uint32_t> wanted_rows;
    for (std::size_t i = 0; i < queries.size(); ++i) {
      if (near_c0.complete_within[i] > 0.0f) wanted_rows.push_back(static_cast<std::uint32_t>(i));
    }
    completed->rows.assign(wanted_rows.size(), {});
    arena.execute([&] {
      tbb::parallel_for(tbb::blocked_range<std::size_t>(0, wanted_rows.size(), 16),
                        [&](const tbb::blocked_range<std::size_t>& range) {
                          for (std::size_t j = range.begin(); j != range.end(); ++j) {
                            const std::uint32_t i = wanted_rows[j];
                            const Eigen::Vector3f& p = positions[queries[i]];
                            std::vector<Neighbor>& row = completed->rows[j];
                            const float within = near_c0.complete_within[i];
                            if (std::isfinite(within)) {
                              view.grid.KnnSearch(points, p, wanted, within, &row);
                              continue;
                            }
                            // No bound from C0: balls growing by 4x until one holds a row
                            // (or every point of the session).
                            for (float r = margin;; r *= 4.0f) {
                              view.grid.KnnSearch(points, p, wanted, r, &row);
                              if (row.size() >= stride || r > kWidestSearch) break;
                            }
                          }
                        });
    });
    for (std::size_t j = 0; j < wanted_rows.size(); ++j) {
      completed->index[wanted_rows[j]] = static_cast<std::uint32_t>(j);
      for (const Neighbor& nb : completed->rows[j]) {
        if (!box.contains(positions[nb.slot])) fetched.push_back(nb.slot);
        if (members != nullptr) members->push_back(nb.slot);
      }
    }
  };
  // The marked C0 points and the points of `far` (any order, repeats), ascending, without
  // repeats and without the points of `a` and `b` (both sorted).
  auto ring_of = [&](const std::vector<std::uint8_t>& marks, std::vector<Slot> far,
                     const std::vector<Slot>& a, const std::vector<Slot>& b) {
    SortUniqueSlots(&far);
    std::vector<Slot> rest, far_rest;
    std::set_difference(far.begin(), far.end(), a.begin(), a.end(), std::back_inserter(rest));
    std::set_difference(rest.begin(), rest.end(), b.begin(), b.end(), std::back_inserter(far_rest));
    std::vector<Slot> marked, ring;
    for (std::size_t c = 0; c < marks.size(); ++c) {
      if (marks[c] != 0) marked.push_back(near[c]);
    }
    ring.reserve(marked.size() + far_rest.size());
    std::set_union(marked.begin(), marked.end(), far_rest.begin(), far_rest.end(),
                   std::back_inserter(ring));
    return ring;
  };

  Nearest scope_near;
  std::vector<std::uint8_t> marks(near.size(), 0);
  nearest_in_c0(scope, &scope_near, &marks);
  Completed scope_completed;
  std::vector<Slot> far;
  complete_all(scope, scope_near, &scope_completed, &far);
  // The scope rows' members outside the scope.
  const std::vector<Slot> outside = ring_of(marks, std::move(far), scope, {});
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");
  // The consensus scale also reads the rows of the members of the boundary rows (the second
  // ring), found the same way.
  const bool two_rings = options.plane_scale == OutlierPlaneScale::kConsensus;
  for (std::size_t i = 0, c = 0; i < outside.size(); ++i) {
    while (c < near.size() && near[c] < outside[i]) ++c;
    if (c < near.size() && near[c] == outside[i]) c0_role[c] = kInFirstRing;
  }
  Nearest outside_near;
  std::fill(marks.begin(), marks.end(), 0);
  nearest_in_c0(outside, &outside_near, two_rings ? &marks : nullptr);
  Completed outside_completed;
  far.clear();
  complete_all(outside, outside_near, &outside_completed, two_rings ? &far : nullptr);
  std::vector<Slot> second;  // the boundary rows' members outside the scope and `outside`
  Nearest second_near;
  Completed second_completed;
  if (two_rings) {
    second = ring_of(marks, std::move(far), scope, outside);
    if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");
    nearest_in_c0(second, &second_near, nullptr);
    complete_all(second, second_near, &second_completed, nullptr);
  }

  // C = C0 and the members of completed rows outside the box, ascending slots.
  SortUniqueSlots(&fetched);
  std::vector<Slot> all;
  all.reserve(near.size() + fetched.size());
  std::merge(near.begin(), near.end(), fetched.begin(), fetched.end(), std::back_inserter(all));
  if (all.size() * 2 > points.size()) return std::nullopt;
  // The indices into `all` of the ascending `slots` (each one in `all`), by one merge walk.
  auto locals_of = [&all](const std::vector<Slot>& slots) {
    std::vector<Slot> local(slots.size());
    for (std::size_t i = 0, c = 0; i < slots.size(); ++i) {
      while (all[c] != slots[i]) ++c;
      local[i] = static_cast<Slot>(c);
    }
    return local;
  };
  auto local_of = [&all](Slot slot) {
    return static_cast<Slot>(std::lower_bound(all.begin(), all.end(), slot) - all.begin());
  };
  const std::vector<Slot> near_local = locals_of(near);
  std::vector<Eigen::Vector3f> local_positions(all.size());
  for (std::size_t c = 0; c < all.size(); ++c) local_positions[c] = positions[all[c]];

  // The rows of `queries` (local ids `local`) in C's numbering.
  auto rows_of = [&](const std::vector<Slot>& local, const Nearest& near_c0,
                     const Completed& completed, KnnGraph* table) {
    *table = KnnGraph(options.k, options.skip, local.size());
    arena.execute([&] {
      tbb::parallel_for(tbb::blocked_range<std::size_t>(0, local.size(), 256),
                        [&](const tbb::blocked_range<std::size_t>& range) {
                          std::vector<Neighbor> found;
                          for (std::size_t i = range.begin(); i != range.end(); ++i) {
                            if (const std::vector<Neighbor>* row = completed.Of(i)) {
                              found.assign(row->begin(), row->end());
                              for (Neighbor& nb : found) nb.slot = local_of(nb.slot);
                            } else {
                              const std::span<const Neighbor> c0 = near_c0.Of(i);
                              found.assign(c0.begin(), c0.end());
                              for (Neighbor& nb : found) nb.slot = near_local[nb.slot];
                            }
                            table->SetRow(i, local[i], &found);
                          }
                        });
    });
  };
  const std::vector<Slot> scope_local = locals_of(scope);
  const std::vector<Slot> outside_local = locals_of(outside);
  const std::vector<Slot> second_local = locals_of(second);
  KnnGraph scope_rows, outside_rows, second_rows;
  rows_of(scope_local, scope_near, scope_completed, &scope_rows);
  rows_of(outside_local, outside_near, outside_completed, &outside_rows);
  if (two_rings) rows_of(second_local, second_near, second_completed, &second_rows);
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");

  // The boundary rows: those of the scope rows' members outside the scope and, for the
  // consensus scale, of their rows' members outside both, exactly as ClassifyOver collects
  // them (the reach counts only these). Per point of C: what it is (kScope, kBoundary for a
  // boundary row, marked in parallel) and where its row is.
  constexpr std::uint8_t kScope = 1, kBoundary = 2;
  std::vector<std::uint8_t> role(all.size(), 0);
  for (Slot c : scope_local) role[c] = kScope;
  std::vector<std::uint32_t> row_at(all.size(), kNoRow);  // row of outside_rows / second_rows
  constexpr std::uint32_t kSecondTable = 0x80000000u;
  for (std::size_t i = 0; i < outside_local.size(); ++i) {
    row_at[outside_local[i]] = static_cast<std::uint32_t>(i);
  }
  for (std::size_t i = 0; i < second_local.size(); ++i) {
    row_at[second_local[i]] = static_cast<std::uint32_t>(i) | kSecondTable;
  }
  // Marks the members of role 0 of `rows` (rows [0, count), or those listed in `which`).
  auto mark_members = [&](const KnnGraph& table, const std::vector<Slot>* which,
                          std::size_t count) {
    arena.execute([&] {
      tbb::parallel_for(
          tbb::blocked_range<std::size_t>(0, count, 512),
          [&](const tbb::blocked_range<std::size_t>& range) {
            for (std::size_t j = range.begin(); j != range.end(); ++j) {
              const std::size_t r = which == nullptr ? j : row_at[(*which)[j]];
              for (Slot q : table.Neighbors(r)) {
                if (std::atomic_ref<std::uint8_t>(role[q]).load(std::memory_order_relaxed) == 0) {
                  std::atomic_ref<std::uint8_t>(role[q]).store(kBoundary,
                                                               std::memory_order_relaxed);
                }
              }
            }
          });
    });
  };
  auto boundary_points = [&] {
    std::vector<Slot> out;
    for (std::size_t c = 0; c < role.size(); ++c) {
      if (role[c] == kBoundary) out.push_back(static_cast<Slot>(c));
    }
    return out;
  };
  mark_members(scope_rows, nullptr, scope_local.size());
  std::vector<Slot> extra = boundary_points();
  // The first ring's rows are all in outside_rows (their points are `outside`); cannot fail,
  // the whole set answers should it ever.
  if (two_rings) {
    for (Slot c : extra) {
      if (row_at[c] == kNoRow || (row_at[c] & kSecondTable) != 0) return std::nullopt;
    }
    mark_members(outside_rows, &extra, extra.size());
    extra = boundary_points();
  }
  KnnGraph extra_rows(options.k, options.skip, extra.size());
  for (std::size_t j = 0; j < extra.size(); ++j) {
    const std::uint32_t at = row_at[extra[j]];
    if (at == kNoRow) return std::nullopt;
    if ((at & kSecondTable) != 0) {
      extra_rows.CopyRow(j, second_rows, at & ~kSecondTable);
    } else {
      extra_rows.CopyRow(j, outside_rows, at);
    }
  }

  OutlierScores scores;
  scores.k = options.k;
  scores.skip = options.skip;
  scores.plane_scale = options.plane_scale;
  scores.slots = scope_local;
  const std::size_t n = scores.slots.size();
  scores.plane.assign(n, 0.0f);
  scores.miniball.assign(n, 0.0f);
  scores.reciprocity.assign(n, 0.0f);
  scores.statistical.assign(n, 0.0f);
  if (absl::Status status =
          ScoreRows(std::span<const Eigen::Vector3f>(local_positions), scope_rows, extra,
                    extra_rows, options, interrupter, arena, scope_near.order, &scores);
      !status.ok()) {
    return absl::StatusOr<OutlierScores>(status);
  }
  scores.near_scope = true;
  scores.ids.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    scores.slots[i] = all[scores.slots[i]];
    scores.ids[i] = points.id(scores.slots[i]);
  }
  return absl::StatusOr<OutlierScores>(std::move(scores));
}

}  // namespace

absl::StatusOr<OutlierScores> ClassifyOutliers(const PointView& view,
                                               std::span<const Slot> scope_slots,
                                               const OutlierOptions& options,
                                               const Interrupter* interrupter) {
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");
  if (auto status = Validate(options); !status.ok()) return status;
  if (std::optional<absl::StatusOr<OutlierScores>> near =
          ClassifyNearScope(view, scope_slots, options, interrupter);
      near.has_value()) {
    return *std::move(near);
  }
  return ClassifyOver(view.points, scope_slots, options, interrupter);
}

std::vector<float> CombineScores(const OutlierScores& scores,
                                 const OutlierCombination& combination) {
  const std::size_t n = scores.size();
  std::vector<float> out(n, 0.0f);
  if (!Validate(combination).ok()) return out;
  const double w[4] = {combination.w_plane, combination.w_miniball, combination.w_reciprocity,
                       combination.w_statistical};
  const bool linear = combination.mode == OutlierCombineMode::kLinear;
  const double norm = linear ? w[0] + w[1] + w[2] + w[3] : std::max({w[0], w[1], w[2], w[3]});
  const float a = static_cast<float>(w[0] / norm);
  const float b = static_cast<float>(w[1] / norm);
  const float c = static_cast<float>(w[2] / norm);
  const float d = static_cast<float>(w[3] / norm);
  const float* pl = scores.plane.data();
  const float* mb = scores.miniball.data();
  const float* bi = scores.reciprocity.data();
  const float* st = scores.statistical.data();
  float* o = out.data();
  if (linear) {
    for (std::size_t i = 0; i < n; ++i) {
      o[i] = std::min(1.0f, a * pl[i] + b * mb[i] + c * bi[i] + d * st[i]);
    }
  } else {
    for (std::size_t i = 0; i < n; ++i) {
      o[i] = std::max(std::max(a * pl[i], b * mb[i]), std::max(c * bi[i], d * st[i]));
    }
  }
  return out;
}

std::vector<PointId> SelectOutliers(const OutlierScores& scores, std::span<const float> combined,
                                    const OutlierOptions& options) {
  const std::span<const PointId> ids(scores.ids);
  return SelectOutlierIds(ids.first(std::min(scores.size(), ids.size())), combined, options);
}

absl::StatusOr<Edit> RemoveOutliers(const PointView& view, std::span<const Slot> scope_slots,
                                    const OutlierOptions& options, const Interrupter* interrupter) {
  absl::StatusOr<OutlierScores> scores = ClassifyOutliers(view, scope_slots, options, interrupter);
  if (!scores.ok()) return scores.status();
  const std::vector<float> combined = CombineScores(*scores, options.combination);
  Edit edit;
  edit.removed = SelectOutliers(*scores, combined, options);
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier removal cancelled");
  return edit;
}

std::vector<std::uint16_t> QuantizeScores(std::span<const float> scores) {
  std::vector<std::uint16_t> out(scores.size());
  const float* in = scores.data();
  std::uint16_t* q = out.data();
  for (std::size_t i = 0; i < scores.size(); ++i) {
    const float x = in[i];
    const float c = x > 0.0f ? std::min(x, 1.0f) : 0.0f;  // NaN fails x > 0: 0
    // lround of the float product, branch-free: in double, p + 0.5 is exact and truncation
    // of a non-negative value is floor, which rounds halves up (away from zero).
    const float p = c * 65535.0f;
    q[i] = static_cast<std::uint16_t>(static_cast<std::int32_t>(static_cast<double>(p) + 0.5));
  }
  return out;
}

}  // namespace scanclean
