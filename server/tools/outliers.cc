#include "server/tools/outliers.h"

#include <algorithm>
#include <atomic>
#include <cfloat>
#include <cmath>
#include <iterator>
#include <limits>
#include <numeric>
#include <utility>

#include <Eigen/Geometry>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_sort.h>
#include <tbb/task_arena.h>

#include "absl/strings/str_cat.h"
#include "server/core/kd_index.h"
#include "server/core/knn_graph.h"
#include "server/core/miniball.h"
#include "server/core/plane_fit.h"
#include "server/tools/outlier_select.h"
#include "server/tools/tool_util.h"

namespace scanclean {
namespace {

// Points per parallel block; cancellation is polled once per block.
constexpr std::size_t kBlock = 1024;
// Rows longer than this are searched through a slot-sorted copy (binary search) instead of a
// linear scan in the reciprocity check.
constexpr int kLinearScanMaxK = 32;
// 1.4826 * MAD estimates the standard deviation of a normal distribution.
constexpr double kMadToSigma = 1.482602218505602;
// Mean absolute deviation of a normal distribution, in units of its standard deviation.
constexpr double kMeanAbsDeviation = 0.7978845608028654;  // sqrt(2 / pi)
// Lower bound of the log-spacing spread (a 1e-6 relative spacing change is rounding).
constexpr double kMinLogSigma = 1e-6;
// Distances up to this many float epsilons of the largest coordinate magnitude involved are
// rounding noise of the stored positions.
constexpr double kRoundingUlps = 8.0;

absl::Status CheckWeight(const char* name, double w) {
  if (!std::isfinite(w) || w < 0.0) {
    return absl::InvalidArgumentError(
        absl::StrCat(name, " must be finite and >= 0, got ", w));
  }
  return absl::OkStatus();
}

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

// The median of `v` (the mean of the two middle values for an even count); reorders `v`.
double MedianInPlace(std::span<double> v) {
  const std::size_t mid = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + mid, v.end());
  double m = v[mid];
  if (v.size() % 2 == 0) m = 0.5 * (m + *std::max_element(v.begin(), v.begin() + mid));
  return m;
}

// Finds the graph row of a slot among the scope rows and the rows of the extra (boundary)
// points, and tells whether a row contains a given slot.
class RowFinder {
 public:
  RowFinder(const PointSet& points, std::span<const Slot> scope, const KnnGraph& scope_graph,
            std::span<const Slot> extra, const KnnGraph& extra_graph)
      : scope_(scope), scope_graph_(scope_graph), extra_(extra), extra_graph_(extra_graph) {
    const std::size_t rows = scope.size() + extra.size();
    if (rows * 8 >= points.slot_count()) {
      dense_.assign(points.slot_count(), kNone);
      for (std::size_t i = 0; i < scope.size(); ++i) dense_[scope[i]] = static_cast<std::uint32_t>(i);
      for (std::size_t i = 0; i < extra.size(); ++i) {
        dense_[extra[i]] = static_cast<std::uint32_t>(scope.size() + i);
      }
    }
  }

  // Combined row index (scope rows first, then extra rows), or kNone.
  std::uint32_t Find(Slot slot) const {
    if (!dense_.empty()) return slot < dense_.size() ? dense_[slot] : kNone;
    auto it = std::lower_bound(scope_.begin(), scope_.end(), slot);
    if (it != scope_.end() && *it == slot) return static_cast<std::uint32_t>(it - scope_.begin());
    it = std::lower_bound(extra_.begin(), extra_.end(), slot);
    if (it != extra_.end() && *it == slot) {
      return static_cast<std::uint32_t>(scope_.size() + (it - extra_.begin()));
    }
    return kNone;
  }

  std::span<const Slot> Row(std::uint32_t row) const {
    return row < scope_.size() ? scope_graph_.Neighbors(row)
                               : extra_graph_.Neighbors(row - scope_.size());
  }

  static constexpr std::uint32_t kNone = 0xffffffffu;

 private:
  std::span<const Slot> scope_;
  const KnnGraph& scope_graph_;
  std::span<const Slot> extra_;
  const KnnGraph& extra_graph_;
  std::vector<std::uint32_t> dense_;
};

bool RowContains(std::span<const Slot> row, Slot slot) {
  bool found = false;
  for (Slot s : row) found |= (s == slot);
  return found;
}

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

// Spreads the low 21 bits of `v` to every third bit.
inline std::uint64_t SpreadBits(std::uint64_t v) {
  v &= 0x1fffffULL;
  v = (v | v << 32) & 0x1f00000000ffffULL;
  v = (v | v << 16) & 0x1f0000ff0000ffULL;
  v = (v | v << 8) & 0x100f00f00f00f00fULL;
  v = (v | v << 4) & 0x10c30c30c30c30c3ULL;
  v = (v | v << 2) & 0x1249249249249249ULL;
  return v;
}

// The rows in Morton (Z-curve) order of their positions, so that consecutive points share
// most neighbours and their positions and graph rows stay in cache. Only changes the order
// of work, never a result.
std::vector<std::uint32_t> SpatialOrder(std::span<const Eigen::Vector3f> positions,
                                        std::span<const Slot> slots) {
  Eigen::AlignedBox3f box;
  for (Slot s : slots) {
    if (positions[s].allFinite()) box.extend(positions[s]);
  }
  std::vector<std::pair<std::uint64_t, std::uint32_t>> keyed(slots.size());
  const Eigen::Vector3f lo = box.isEmpty() ? Eigen::Vector3f::Zero() : box.min();
  const float extent = box.isEmpty() ? 0.0f : box.sizes().maxCoeff();
  const float scale = extent > 0.0f ? 2097151.0f / extent : 0.0f;
  tbb::parallel_for(tbb::blocked_range<std::size_t>(0, slots.size(), 1 << 14),
                    [&](const tbb::blocked_range<std::size_t>& range) {
                      for (std::size_t i = range.begin(); i != range.end(); ++i) {
                        const Eigen::Vector3f& p = positions[slots[i]];
                        std::uint64_t code = ~0ULL;
                        if (p.allFinite()) {
                          const Eigen::Vector3f q = ((p - lo) * scale).cwiseMax(0.0f);
                          code = SpreadBits(static_cast<std::uint64_t>(q.x())) |
                                 SpreadBits(static_cast<std::uint64_t>(q.y())) << 1 |
                                 SpreadBits(static_cast<std::uint64_t>(q.z())) << 2;
                        }
                        keyed[i] = {code, static_cast<std::uint32_t>(i)};
                      }
                    });
  tbb::parallel_sort(keyed.begin(), keyed.end());
  std::vector<std::uint32_t> order(slots.size());
  for (std::size_t i = 0; i < keyed.size(); ++i) order[i] = keyed[i].second;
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

bool ParseOutlierCombineMode(std::string_view name, OutlierCombineMode* mode) {
  if (name == "linear") {
    *mode = OutlierCombineMode::kLinear;
    return true;
  }
  if (name == "max") {
    *mode = OutlierCombineMode::kMax;
    return true;
  }
  return false;
}

std::string_view OutlierCombineModeName(OutlierCombineMode mode) {
  return mode == OutlierCombineMode::kLinear ? "linear" : "max";
}

bool ParseOutlierPlaneScale(std::string_view name, OutlierPlaneScale* scale) {
  if (name == "local") {
    *scale = OutlierPlaneScale::kLocal;
    return true;
  }
  if (name == "neighbourhood") {
    *scale = OutlierPlaneScale::kNeighbourhood;
    return true;
  }
  return false;
}

std::string_view OutlierPlaneScaleName(OutlierPlaneScale scale) {
  return scale == OutlierPlaneScale::kLocal ? "local" : "neighbourhood";
}

absl::Status Validate(const OutlierCombination& c) {
  if (auto s = CheckWeight("w_plane", c.w_plane); !s.ok()) return s;
  if (auto s = CheckWeight("w_miniball", c.w_miniball); !s.ok()) return s;
  if (auto s = CheckWeight("w_reciprocity", c.w_reciprocity); !s.ok()) return s;
  if (auto s = CheckWeight("w_statistical", c.w_statistical); !s.ok()) return s;
  if (c.w_plane + c.w_miniball + c.w_reciprocity + c.w_statistical <= 0.0) {
    return absl::InvalidArgumentError(
        "w_plane, w_miniball, w_reciprocity and w_statistical are all 0: at least one weight "
        "must be > 0");
  }
  if (c.mode != OutlierCombineMode::kLinear && c.mode != OutlierCombineMode::kMax) {
    return absl::InvalidArgumentError("mode must be linear or max");
  }
  return absl::OkStatus();
}

absl::Status Validate(const OutlierOptions& options) {
  if (options.k < OutlierOptions::kMinK || options.k > OutlierOptions::kMaxK) {
    return absl::InvalidArgumentError(absl::StrCat("k must be in [", OutlierOptions::kMinK, ", ",
                                                   OutlierOptions::kMaxK, "], got ", options.k));
  }
  if (options.skip < 0 || options.skip > OutlierOptions::kMaxSkip) {
    return absl::InvalidArgumentError(absl::StrCat(
        "skip must be in [0, ", OutlierOptions::kMaxSkip, "], got ", options.skip));
  }
  if (options.threads < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("threads must be >= 0 (0 = all cores), got ", options.threads));
  }
  if (options.plane_scale != OutlierPlaneScale::kLocal &&
      options.plane_scale != OutlierPlaneScale::kNeighbourhood) {
    return absl::InvalidArgumentError("plane_scale must be local or neighbourhood");
  }
  if (auto s = Validate(options.combination); !s.ok()) return s;
  if (options.threshold.has_value() && options.percent.has_value()) {
    return absl::InvalidArgumentError("threshold and percent are exclusive: set one of them");
  }
  if (options.threshold.has_value() &&
      !(*options.threshold >= 0.0 && *options.threshold <= 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("threshold must be in [0, 1], got ", *options.threshold));
  }
  if (options.percent.has_value() && !(*options.percent >= 0.0 && *options.percent <= 100.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("percent must be in [0, 100], got ", *options.percent));
  }
  return absl::OkStatus();
}

namespace {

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
        const bool inside =
            in_scope.empty() ? std::binary_search(scores.slots.begin(), scores.slots.end(), q)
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
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");
  scores.reach = GraphReach(*graph, points.positions()) +
                 (extra.empty() ? 0.0f : GraphReach(extra_graph, points.positions()));
  const RowFinder finder(points, scores.slots, *graph, extra, extra_graph);

  // With long rows, a slot-sorted copy of every row makes "p in N_q" a binary search.
  const int k = options.k;
  std::vector<Slot> sorted_rows;
  const bool use_sorted = k > kLinearScanMaxK;
  const std::size_t total_rows = n + extra.size();

  const auto positions = points.positions();
  std::vector<double> log_spacing(n, std::numeric_limits<double>::quiet_NaN());
  // Plane fit distances per row (scope rows, then boundary rows) for the neighbourhood scale.
  const bool pooled_plane = options.plane_scale == OutlierPlaneScale::kNeighbourhood;
  std::vector<double> plane_d, plane_dbar;
  if (pooled_plane) {
    plane_d.assign(n, 0.0);
    plane_dbar.assign(total_rows, 0.0);
  }
  std::atomic<bool> cancelled{false};
  tbb::task_arena arena(ResolveThreads(options.threads));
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

    const std::vector<std::uint32_t> order = SpatialOrder(positions, scores.slots);
    tbb::parallel_for(
        tbb::blocked_range<std::size_t>(0, n, kBlock),
        [&](const tbb::blocked_range<std::size_t>& range) {
          if (cancelled.load(std::memory_order_relaxed)) return;
          if (WasCancelled(interrupter)) {
            cancelled.store(true, std::memory_order_relaxed);
            return;
          }
          MiniballSolver solver;
          std::vector<Eigen::Vector3d> local;
          local.reserve(k);
          for (std::size_t o = range.begin(); o != range.end(); ++o) {
            const std::size_t i = order[o];
            const Slot slot = scores.slots[i];
            const Eigen::Vector3f& pf = positions[slot];
            if (!pf.allFinite()) {
              scores.plane[i] = scores.miniball[i] = scores.reciprocity[i] = 1.0f;
              scores.statistical[i] = 1.0f;
              continue;
            }
            const std::span<const Slot> neighbors = graph->Neighbors(i);
            const std::span<const float> dist2 = graph->Dist2(i);
            const std::size_t count = neighbors.size();
            if (count == 0) continue;  // no evidence: every criterion 0
            const Eigen::Vector3d p = pf.cast<double>();
            local.clear();
            double spacing = 0.0;
            float magnitude = pf.cwiseAbs().maxCoeff();
            for (std::size_t j = 0; j < count; ++j) {
              const Eigen::Vector3f& q = positions[neighbors[j]];
              magnitude = std::max(magnitude, q.cwiseAbs().maxCoeff());
              local.push_back(q.cast<double>() - p);
              spacing += std::sqrt(static_cast<double>(dist2[j]));
            }
            // Distances below the rounding of the float coordinates carry no information:
            // they count as 0 (so that exactly planar, collinear or coincident input is
            // scored as such).
            const double tol = kRoundingUlps * FLT_EPSILON * static_cast<double>(magnitude);
            auto clean = [tol](double x) { return x <= tol ? 0.0 : x; };
            spacing /= static_cast<double>(count);
            log_spacing[i] = std::log(std::max(spacing, static_cast<double>(FLT_MIN)));

            // Plane fit (eq. 2-3); p is the origin of `local`. With the neighbourhood scale the
            // score is set below, once every row's dbar is known.
            const PlaneDistances plane =
                FitPlaneDistances(std::span<const Eigen::Vector3d>(local), magnitude);
            scores.plane[i] = Ratio(plane.d, plane.dbar);
            if (pooled_plane) {
              plane_d[i] = plane.d;
              plane_dbar[i] = plane.dbar;
            }

            // Miniball (eq. 4).
            const EnclosingSphere sphere = solver.Solve(std::span<const Eigen::Vector3d>(local));
            scores.miniball[i] =
                Ratio(clean(sphere.center.norm()),
                      2.0 * clean(sphere.radius) / std::sqrt(static_cast<double>(count)));

            // Reciprocity (eq. 5).
            int unidirectional = 0;
            for (Slot q : neighbors) {
              const std::uint32_t r = finder.Find(q);
              if (r == RowFinder::kNone || !row_contains(r, slot)) ++unidirectional;
            }
            scores.reciprocity[i] =
                static_cast<float>(unidirectional) / static_cast<float>(count);
          }
        });
    if (!pooled_plane || cancelled.load()) return;
    // dbar of the boundary rows (neighbours outside the scope), as if they were scored.
    tbb::parallel_for(
        tbb::blocked_range<std::size_t>(n, total_rows, kBlock),
        [&](const tbb::blocked_range<std::size_t>& range) {
          std::vector<Eigen::Vector3d> local;
          for (std::size_t r = range.begin(); r != range.end(); ++r) {
            const Eigen::Vector3f& pf = positions[extra[r - n]];
            const std::span<const Slot> neighbors = extra_graph.Neighbors(r - n);
            if (neighbors.empty() || !pf.allFinite()) continue;
            const Eigen::Vector3d p = pf.cast<double>();
            float magnitude = pf.cwiseAbs().maxCoeff();
            local.clear();
            for (Slot q : neighbors) {
              magnitude = std::max(magnitude, positions[q].cwiseAbs().maxCoeff());
              local.push_back(positions[q].cast<double>() - p);
            }
            plane_dbar[r] =
                FitPlaneDistances(std::span<const Eigen::Vector3d>(local), magnitude).dbar;
          }
        });
    // Neighbourhood scale: d / (d + sqrt(dbar_p * median of dbar over p and N_p)).
    tbb::parallel_for(
        tbb::blocked_range<std::size_t>(0, n, kBlock),
        [&](const tbb::blocked_range<std::size_t>& range) {
          std::vector<double> pool;
          for (std::size_t i = range.begin(); i != range.end(); ++i) {
            const std::span<const Slot> neighbors = graph->Neighbors(i);
            if (neighbors.empty() || !positions[scores.slots[i]].allFinite()) continue;
            pool.assign(1, plane_dbar[i]);
            for (Slot q : neighbors) {
              const std::uint32_t r = finder.Find(q);
              if (r != RowFinder::kNone) pool.push_back(plane_dbar[r]);
            }
            const double scale = std::sqrt(plane_dbar[i] * MedianInPlace(std::span<double>(pool)));
            scores.plane[i] = Ratio(plane_d[i], scale);
          }
        });
  });
  if (cancelled.load() || WasCancelled(interrupter)) {
    return absl::CancelledError("outlier classification cancelled");
  }
  ReportProgress(interrupter, "outliers", 0.9);

  // Statistical criterion: log mean spacing against the scope's robust distribution.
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
  ReportProgress(interrupter, "outliers", 1.0);
  return scores;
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

// Calls `fn(slot)` for every point of the session within `r` of `c` (and some in its
// bounding box beyond) that lies outside `inner`: the ball's bounding box minus `inner`, cut
// into at most six boxes queried on the session grid, so that a wide ball mostly inside
// `inner` visits only the cells of its protruding part.
template <typename Fn>
void ForEachInBallOutside(const PointView& view, const Eigen::Vector3f& c, float r,
                          const Eigen::AlignedBox3f& inner, Fn&& fn) {
  const auto positions = view.points.positions();
  const double r2 = static_cast<double>(r) * static_cast<double>(r);
  const Eigen::Vector3d cd = c.cast<double>();
  auto visit = [&](const Eigen::AlignedBox3f& part) {
    if (part.isEmpty()) return;
    view.grid.ForEachInBox(view.points, part, [&](Slot slot) {
      if ((positions[slot].cast<double>() - cd).squaredNorm() <= r2) fn(slot);
    });
  };
  Eigen::AlignedBox3f rest((c.array() - r).matrix(), (c.array() + r).matrix());
  for (int a = 0; a < 3 && !rest.isEmpty(); ++a) {
    Eigen::AlignedBox3f below = rest;
    below.max()[a] = std::min(rest.max()[a], inner.min()[a]);
    visit(below);
    Eigen::AlignedBox3f above = rest;
    above.min()[a] = std::max(rest.min()[a], inner.max()[a]);
    visit(above);
    rest.min()[a] = std::max(rest.min()[a], inner.min()[a]);
    rest.max()[a] = std::min(rest.max()[a], inner.max()[a]);
  }
}

// A scope much smaller than the set is classified over a copy of the points near it, so
// that the kNN trees cover those instead of the whole session (a brush of 10k points in a
// session of millions). The copy keeps the slot order, so neighbour ties break the same way,
// and the result is exactly ClassifyOver's over the whole set.
//
// Why. A row over a subset C is the whole set's row whenever C holds every point of the set
// within the row's (l+k)-th distance over C (distances over a subset are never shorter).
// ClassifyOver reads the rows of the scope points and of their neighbours outside the scope.
// So the copy is built per row instead of as one box grown by the largest reach: C0 = the
// points in the scope's bounds grown by a margin of a few rows' radii; every scope point p
// gets an upper bound of its (l+k)-th distance from the l+k+1 nearest of C0; when that ball
// leaves the box, the session's points in its protruding part join the copy. The rows' members
// outside the scope (a superset: the l+k+1 nearest of C0 and the fetched points in the ball)
// get the same treatment. A scattered outlier, whose row reaches far, then adds only the few
// points of its own ball instead of growing the copy around the whole scope.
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
  const float margin =
      2.0f * view.grid.cell_size() * std::sqrt(std::max(1.0f, static_cast<float>(wanted) / 17.0f));
  const Eigen::AlignedBox3f box((bounds.min().array() - margin).matrix(),
                               (bounds.max().array() + margin).matrix());
  std::vector<Slot> near;
  view.grid.ForEachInBox(points, box, [&](Slot slot) { near.push_back(slot); });
  near.insert(near.end(), scope.begin(), scope.end());  // non-finite scope points too
  std::sort(near.begin(), near.end());
  near.erase(std::unique(near.begin(), near.end()), near.end());
  if (near.size() * 2 > points.size()) return std::nullopt;
  std::vector<Eigen::Vector3f> near_positions(near.size());
  for (std::size_t i = 0; i < near.size(); ++i) near_positions[i] = positions[near[i]];
  KdIndex index;
  if (!index.Build(near_positions).ok() || index.size() < static_cast<std::size_t>(wanted)) {
    return std::nullopt;
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");

  // Which points of C0 are scope points (both lists are sorted).
  std::vector<std::uint8_t> in_scope(near.size(), 0);
  for (std::size_t i = 0, j = 0; i < scope.size(); ++i) {
    while (near[j] != scope[i]) ++j;
    in_scope[j] = 1;
  }
  // Upper bounds of the (l+k)-th distance over C0 of `queries`, with those of their l+k+1
  // nearest that are not scope points (global slots) in `members` (row-major, `wanted` per
  // query, kNoSlot elsewhere) when asked for.
  const std::size_t stride = static_cast<std::size_t>(wanted);
  auto bound_rows = [&](const std::vector<Slot>& queries, std::vector<float>* radius,
                        std::vector<Slot>* members) {
    radius->assign(queries.size(), 0.0f);
    if (members != nullptr) members->assign(queries.size() * stride, kNoSlot);
    tbb::task_arena arena(ResolveThreads(options.threads));
    arena.execute([&] {
      tbb::parallel_for(tbb::blocked_range<std::size_t>(0, queries.size(), kBlock),
                        [&](const tbb::blocked_range<std::size_t>& range) {
                          std::vector<Neighbor> found;
                          found.reserve(stride);
                          for (std::size_t i = range.begin(); i != range.end(); ++i) {
                            const Eigen::Vector3f& p = positions[queries[i]];
                            if (!p.allFinite()) continue;  // no row
                            index.Knn(p, wanted, &found);
                            (*radius)[i] = std::sqrt(found.back().dist2);
                            if (members == nullptr) continue;
                            for (std::size_t j = 0; j < found.size(); ++j) {
                              const Slot local = found[j].slot;
                              if (in_scope[local] == 0) (*members)[i * stride + j] = near[local];
                            }
                          }
                        });
    });
  };
  std::vector<Slot> fetched;  // points of the session outside the box that join the copy
  std::vector<Slot> outside;  // points outside the scope whose rows may be read
  auto cover = [&](Slot slot, float r, bool collect) {
    const Eigen::Vector3f& p = positions[slot];
    if (!p.allFinite()) return;
    const float safe = SafeRadius(r, std::max(magnitude, p.cwiseAbs().maxCoeff()));
    if (BallInBox(p, safe, box)) return;
    ForEachInBallOutside(view, p, safe, box, [&](Slot s) {
      fetched.push_back(s);
      if (collect) outside.push_back(s);
    });
  };
  std::vector<float> radius;
  std::vector<Slot> members;
  bound_rows(scope, &radius, &members);
  for (std::size_t i = 0; i < scope.size(); ++i) {
    cover(scope[i], radius[i], true);
    for (std::size_t j = 0; j < stride; ++j) {
      const Slot s = members[i * stride + j];
      if (s != kNoSlot) outside.push_back(s);
    }
  }
  std::sort(outside.begin(), outside.end());
  outside.erase(std::unique(outside.begin(), outside.end()), outside.end());
  {
    std::vector<Slot> rest;
    rest.reserve(outside.size());
    std::set_difference(outside.begin(), outside.end(), scope.begin(), scope.end(),
                        std::back_inserter(rest));
    outside.swap(rest);
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");
  bound_rows(outside, &radius, nullptr);
  for (std::size_t i = 0; i < outside.size(); ++i) cover(outside[i], radius[i], false);

  near.insert(near.end(), fetched.begin(), fetched.end());
  std::sort(near.begin(), near.end());
  near.erase(std::unique(near.begin(), near.end()), near.end());
  if (near.size() * 2 > points.size()) return std::nullopt;
  PointSet copy(points.origin());
  copy.Reserve(near.size());
  for (Slot s : near) copy.Add(positions[s]);
  std::vector<Slot> local_scope(scope.size());
  for (std::size_t i = 0; i < scope.size(); ++i) {
    local_scope[i] = static_cast<Slot>(std::lower_bound(near.begin(), near.end(), scope[i]) -
                                       near.begin());
  }
  absl::StatusOr<OutlierScores> scores = ClassifyOver(copy, local_scope, options, interrupter);
  if (!scores.ok()) return scores;
  for (std::size_t i = 0; i < scores->size(); ++i) {
    scores->slots[i] = near[scores->slots[i]];
    scores->ids[i] = points.id(scores->slots[i]);
  }
  return scores;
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
                                    const OutlierOptions& options,
                                    const Interrupter* interrupter) {
  absl::StatusOr<OutlierScores> scores =
      ClassifyOutliers(view, scope_slots, options, interrupter);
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
