#include "server/tools/outliers/criteria.h"

#include <tbb/blocked_range.h>
#include <tbb/enumerable_thread_specific.h>
#include <tbb/parallel_for.h>
#include <tbb/task_group.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cfloat>
#include <cmath>
#include <iterator>
#include <limits>
#include <optional>
#include <utility>
#include <vector>

#include "server/core/miniball.h"
#include "server/core/plane_fit.h"
#include "server/core/row_fit.h"
#include "server/tools/outliers/graph.h"
#include "server/tools/outliers/rows.h"
#include "server/tools/tool_util.h"

namespace scanclean::outliers_internal {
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
// Lower bound of the log-spacing spread (a 1e-6 relative spacing change is rounding).
constexpr double kMinLogSigma = 1e-6;
// The statistical criterion judges p against the spacing of its neighbourhood where that is
// sparser than the scope's median, by at most this much in log spacing (a factor 2).
constexpr double kSparseShift = 0.6931471805599453;  // ln 2
// The consensus scale on quantised scans: when at least this share of the scope's rows are
// exactly planar (robust noise 0), the noise scale is held at kQuantisedFloor times the median
// noise of the other rows (docs/tools/outliers.md, plane fit).
constexpr double kQuantisedShare = 0.1;
constexpr double kQuantisedFloor = 2.0;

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

}  // namespace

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
  const int k = ChosenK(options);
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
  double noise_floor = 0.0;  // the consensus scale's floor on quantised scans (measure_noise)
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
    // The log spacing of the boundary rows (the neighbours outside the scope), for the
    // neighbourhood's own spacing below.
    std::vector<double> extra_log(extra.size(), std::numeric_limits<double>::quiet_NaN());
    for (std::size_t j = 0; j < extra.size(); ++j) {
      const std::span<const float> d2 = extra_rows.Dist2(j);
      if (d2.empty() || !positions[extra[j]].allFinite()) continue;
      double spacing = 0.0;
      for (float d : d2) spacing += std::sqrt(static_cast<double>(d));
      spacing /= static_cast<double>(d2.size());
      extra_log[j] = std::log(std::max(spacing, static_cast<double>(FLT_MIN)));
    }
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, n, block),
                      [&](const tbb::blocked_range<std::size_t>& range) {
                        std::vector<double> around;
                        for (std::size_t i = range.begin(); i != range.end(); ++i) {
                          const double v = log_spacing[i];
                          if (!std::isfinite(v))
                            continue;  // keeps 1 (non-finite p) or 0 (no neighbours)
                          // The reference is the scope's median, raised to the spacing of p's
                          // neighbourhood (the median over p and N_p) where that is sparser, by at
                          // most kSparseShift: a sparse region of the surface is judged by its own
                          // spacing, an outlier among other outliers (whose neighbourhood is much
                          // sparser still) by the surface's.
                          around.assign(1, v);
                          for (Slot q : rows.Neighbors(i)) {
                            const std::uint32_t r = finder.Find(q);
                            if (r == kNoRow) continue;
                            const double w = r < n ? log_spacing[r] : extra_log[r - n];
                            if (std::isfinite(w)) around.push_back(w);
                          }
                          const double local = MedianInPlace(std::span<double>(around));
                          const double reference =
                              median + std::clamp(local - median, 0.0, kSparseShift);
                          const double s = std::max(0.0, (v - reference) / unit);
                          scores.statistical[i] = static_cast<float>(s / (1.0 + s));
                        }
                      });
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

      // Reciprocity (eq. 5): p is in q's neighbourhood when it is in N_q or, with the skip,
      // nearer to q than N_q's first member (among the l nearest N_q passes over). The rows
      // of the neighbours are kept for the consensus scale's pools.
      int unidirectional = 0;
      std::uint32_t* members =
          consensus ? member_rows.data() + i * static_cast<std::size_t>(k) : nullptr;
      const Eigen::Vector3f& pf = positions[slot];
      for (std::size_t j = 0; j < count; ++j) {
        const std::uint32_t r = finder.Find(neighbors[j]);
        if (members != nullptr) members[j] = r;
        if (r == kNoRow) {
          ++unidirectional;
          continue;
        }
        bool reciprocal = row_contains(r, slot);
        if (!reciprocal && ChosenSkip(options) > 0) {
          // The squared distance summed in float over x, y, z, as the rows' distances are.
          const Eigen::Vector3f& qf = positions[neighbors[j]];
          const float dx = pf.x() - qf.x(), dy = pf.y() - qf.y(), dz = pf.z() - qf.z();
          const float d2 = dx * dx + dy * dy + dz * dz;
          reciprocal = d2 < finder.FirstDist2(r);
        }
        unidirectional += reciprocal ? 0 : 1;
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
    // The consensus scale's noise over the scope's fitted rows: its median (reported) and, when
    // many rows are exactly planar (a quantised scan, whose terraces give noise 0), the floor
    // of the noise scale.
    auto measure_noise = [&] {
      std::vector<double> noise, positive;
      std::size_t zeros = 0;
      for (std::size_t r = 0; r < n; ++r) {
        if (plane_hull[r].dimension < 0) continue;  // no fit: no neighbours or not finite
        noise.push_back(plane_dbar[r]);
        if (plane_dbar[r] > 0.0) {
          positive.push_back(plane_dbar[r]);
        } else {
          ++zeros;
        }
      }
      scores.scales.noise = MedianInPlace(std::span<double>(noise));
      if (!noise.empty() &&
          static_cast<double>(zeros) >= kQuantisedShare * static_cast<double>(noise.size())) {
        noise_floor = kQuantisedFloor * MedianInPlace(std::span<double>(positive));
      }
      scores.scales.noise_floor = noise_floor;
    };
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
              scores.plane[i] = Ratio(MedianInPlace(std::span<double>(dist)),
                                      std::max(pool_set->TakeMedian(), noise_floor));
            }
          });
    };
    if (cancelled.load()) return;
    if (consensus) measure_noise();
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

absl::StatusOr<OutlierScores> ClassifyOver(const PointSet& points,
                                           std::span<const Slot> scope_slots,
                                           const OutlierOptions& options,
                                           const Interrupter* interrupter) {
  OutlierScores scores;
  scores.k = ChosenK(options);
  scores.skip = ChosenSkip(options);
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
  graph_options.k = ChosenK(options);
  graph_options.skip = ChosenSkip(options);
  graph_options.threads = options.threads;
  tbb::task_arena arena(ResolveThreads(options.threads));
  // The rows on a uniform grid (the tree's rows, bit for bit, for about a fifth of the work on
  // scans), or from the tree when the grid would be too coarse.
  const RowGrid grid(points, ChosenK(options) + ChosenSkip(options) + 1);
  auto rows_of = [&](std::span<const Slot> queries) {
    return grid.usable()
               ? grid.Rows(queries, ChosenK(options), ChosenSkip(options), arena, interrupter)
               : BuildKnnGraph(points, queries, graph_options, interrupter);
  };
  absl::StatusOr<KnnGraph> graph = rows_of(scores.slots);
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
    absl::StatusOr<KnnGraph> g = rows_of(extra);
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
      absl::StatusOr<KnnGraph> g = rows_of(second);
      if (!g.ok()) return g.status();
      std::vector<Slot> both;
      both.reserve(extra.size() + second.size());
      std::merge(extra.begin(), extra.end(), second.begin(), second.end(),
                 std::back_inserter(both));
      KnnGraph merged(ChosenK(options), ChosenSkip(options), both.size());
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
  if (absl::Status status = ScoreRows(points.positions(), *graph, extra, extra_graph, options,
                                      interrupter, arena, {}, &scores);
      !status.ok()) {
    return status;
  }
  return scores;
}

}  // namespace scanclean::outliers_internal
