#include "server/tools/outliers.h"

#include <algorithm>
#include <atomic>
#include <cfloat>
#include <cmath>
#include <limits>
#include <numeric>
#include <utility>

#include <Eigen/Geometry>

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/parallel_sort.h>
#include <tbb/task_arena.h>

#include "absl/strings/str_cat.h"
#include "server/core/knn_graph.h"
#include "server/core/miniball.h"
#include "server/core/plane_fit.h"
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

            // Plane fit (eq. 2-3); p is the origin of `local`.
            const PlaneFit fit = FitPlane(local);
            double dbar = 0.0;
            for (const Eigen::Vector3d& q : local) dbar += clean(fit.DistanceToHull(q));
            dbar /= static_cast<double>(count);
            scores.plane[i] = Ratio(clean(fit.DistanceToHull(Eigen::Vector3d::Zero())), dbar);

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

// A scope much smaller than the set is classified over a copy of the points near it, so
// that the kNN trees cover those instead of the whole session (a brush of 10k points in a
// session of millions). The copy keeps the slot order, so neighbour ties break the same way.
// The result is exactly ClassifyOver's: every row read comes from a point within the scope's
// bounds grown by the reach, and the kNN distances of a subset are never shorter than those
// of the whole set, so when the copy holds every point within that grown box (checked on the
// reach it reports, with a margin), each row, and with it every score, is the same as over
// the whole set. Otherwise the box is grown and tried again, or the whole set is used.
// Returns nullopt when the whole set should be used.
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
  float margin = view.grid.cell_size();
  std::vector<Slot> near;
  for (int attempt = 0; attempt < 4 && std::isfinite(margin); ++attempt) {
    const Eigen::AlignedBox3f box((bounds.min().array() - margin).matrix(),
                                 (bounds.max().array() + margin).matrix());
    near.clear();
    view.grid.ForEachInBox(points, box, [&](Slot slot) { near.push_back(slot); });
    near.insert(near.end(), scope.begin(), scope.end());  // non-finite scope points too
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
    const float reach = scores->reach;
    // Distances are float computations on the same coordinates: allow for their rounding.
    const float needed =
        reach * (1.0f + 1e-5f) + 16.0f * FLT_EPSILON * (magnitude + reach);
    if (std::isfinite(reach) && needed < margin) {
      for (std::size_t i = 0; i < scores->size(); ++i) {
        scores->slots[i] = near[scores->slots[i]];
        scores->ids[i] = points.id(scores->slots[i]);
      }
      return scores;
    }
    margin = std::isfinite(reach) ? std::max(2.0f * margin, 1.25f * needed) : margin * 4.0f;
  }
  return std::nullopt;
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
  const std::size_t n = std::min(scores.size(), combined.size());
  std::vector<PointId> out;
  if (options.percent.has_value()) {
    const double want = std::round(*options.percent / 100.0 * static_cast<double>(n));
    const std::size_t count = want <= 0.0 ? 0 : std::min(n, static_cast<std::size_t>(want));
    if (count == 0) return out;
    std::vector<std::uint32_t> order(n);
    std::iota(order.begin(), order.end(), 0u);
    auto key = [&](std::uint32_t i) { return std::isnan(combined[i]) ? -1.0f : combined[i]; };
    auto before = [&](std::uint32_t x, std::uint32_t y) {
      const float kx = key(x), ky = key(y);
      if (kx != ky) return kx > ky;
      return scores.ids[x] < scores.ids[y];
    };
    if (count < n) std::nth_element(order.begin(), order.begin() + count, order.end(), before);
    out.reserve(count);
    for (std::size_t i = 0; i < count; ++i) out.push_back(scores.ids[order[i]]);
  } else {
    const float threshold =
        static_cast<float>(options.threshold.value_or(OutlierOptions::kDefaultThreshold));
    for (std::size_t i = 0; i < n; ++i) {
      if (combined[i] > threshold) out.push_back(scores.ids[i]);
    }
  }
  std::sort(out.begin(), out.end());
  return out;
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
  for (std::size_t i = 0; i < scores.size(); ++i) {
    const float x = scores[i];
    const float c = std::isnan(x) ? 0.0f : std::clamp(x, 0.0f, 1.0f);
    out[i] = static_cast<std::uint16_t>(std::lround(c * 65535.0f));
  }
  return out;
}

}  // namespace scanclean
