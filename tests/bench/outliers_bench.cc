// Outlier preview benchmarks (paper §5.3.4: the user moves sliders over cached criteria):
//  - BM_ReweightCached/<points>: one slider move over a whole-session classification of a
//    noisy unit sphere held in the session's cache: the cached lookup (scope resolution and id
//    check), CombineScores with new weights, the threshold cut, the percent cut and the
//    quantisation of the combined score for the wire. Counters split the parts (ms, mean).
//  - BM_BrushClassify/<points>: a brush-confined classification of ~10k points in that
//    session, as a preview right after an edit (cache miss): scope resolution, the kNN rows
//    over the points near the brush, the four criteria.
//  - BM_BrushClassifyLoneOutlier/<points>: the same for a small brush around one scattered
//    outlier (one or two points whose rows reach far).
// total_ms, total_cpu_ms, median_cpu_ms and worst_cpu_ms are the wall and process CPU times of
// one whole iteration.
// The sessions are built once per size (the 1M-point classification in the fixture takes
// seconds, outside the timed loops).
#include <benchmark/benchmark.h>
#include <time.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <memory>
#include <random>
#include <span>
#include <vector>

#include "server/core/point_set.h"
#include "server/core/row_fit.h"
#include "server/session/outlier_cache.h"
#include "server/session/session.h"
#include "server/tools/outliers/outliers.h"
#include "server/tools/scope.h"

namespace scanclean {
namespace {

using Clock = std::chrono::steady_clock;

double Ms(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

// CPU time of the whole process (every thread), ms: on a loaded machine the wall times above
// include waiting for a core, this does not.
double ProcessCpuMs() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) * 1e3 + static_cast<double>(t.tv_nsec) * 1e-6;
}

// `n` points on the unit sphere with Gaussian radial noise (sigma 0.002) and 1 % scattered
// outliers in [-1.5, 1.5]^3, fixed seed, at a far-away origin.
PointSet NoisySphere(std::size_t n) {
  std::mt19937_64 rng(12345);
  std::normal_distribution<float> gauss(0.0f, 1.0f);
  std::uniform_real_distribution<float> u(-1.5f, 1.5f);
  PointSet set(Eigen::Vector3d(350000.0, 5800000.0, 120.0));
  set.Reserve(n);
  const std::size_t outliers = n / 100;
  for (std::size_t i = 0; i + outliers < n; ++i) {
    Eigen::Vector3f d(gauss(rng), gauss(rng), gauss(rng));
    d.normalize();
    set.Add(d * (1.0f + 0.002f * gauss(rng)));
  }
  for (std::size_t i = 0; i < outliers; ++i) set.Add(Eigen::Vector3f(u(rng), u(rng), u(rng)));
  return set;
}

std::unique_ptr<Session>& SessionOf(std::size_t n) {
  static std::map<std::size_t, std::unique_ptr<Session>> sessions;
  auto& s = sessions[n];
  if (!s) s = Session::Create("s-bench", "bench", NoisySphere(n));
  return s;
}

OutlierOptions BaseOptions() {
  OutlierOptions o;
  o.k = 16;
  o.skip = 0;
  return o;
}

void BM_ReweightCached(benchmark::State& state) {
  const std::size_t n = static_cast<std::size_t>(state.range(0));
  Session& session = *SessionOf(n);
  const ToolScope all;
  // Fill the cache once (a full classification).
  double classify_ms = 0.0;
  session.Read("bench", [&](const SessionView& view) {
    const auto start = Clock::now();
    absl::StatusOr<CachedOutlierScores> r =
        ClassifyOutliersCached(session.outlier_cache(), view, "bench", all, BaseOptions());
    classify_ms = Ms(start);
    if (!r.ok()) state.SkipWithError(r.status().ToString().c_str());
  });
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> w(0.0, 1.0);
  double lookup = 0, combine = 0, threshold = 0, percent = 0, quantise = 0, total = 0, cpu = 0;
  std::size_t removed = 0;
  for (auto _ : state) {
    OutlierOptions o = BaseOptions();
    o.combination.w_plane = 0.1 + w(rng);
    o.combination.w_miniball = w(rng);
    o.combination.w_reciprocity = w(rng);
    o.combination.w_statistical = 0.1 + w(rng);
    o.combination.mode = w(rng) < 0.5 ? OutlierCombineMode::kLinear : OutlierCombineMode::kMax;
    session.Read("bench", [&](const SessionView& view) {
      const auto begin = Clock::now();
      const double cpu_begin = ProcessCpuMs();
      auto t = begin;
      absl::StatusOr<CachedOutlierScores> r =
          ClassifyOutliersCached(session.outlier_cache(), view, "bench", all, o);
      lookup += Ms(t);
      if (!r.ok() || !r->cached) {
        state.SkipWithError("the cache did not answer");
        return;
      }
      t = Clock::now();
      const std::vector<float> combined = CombineScores(*r->scores, o.combination);
      combine += Ms(t);
      t = Clock::now();
      o.threshold = 0.3 + 0.6 * w(rng);
      removed += SelectOutliers(*r->scores, combined, o).size();
      threshold += Ms(t);
      t = Clock::now();
      o.threshold.reset();
      o.percent = 5.0 * w(rng);
      removed += SelectOutliers(*r->scores, combined, o).size();
      percent += Ms(t);
      t = Clock::now();
      benchmark::DoNotOptimize(QuantizeScores(combined));
      quantise += Ms(t);
      total += Ms(begin);
      cpu += ProcessCpuMs() - cpu_begin;
    });
  }
  const double iterations = static_cast<double>(std::max<std::int64_t>(1, state.iterations()));
  state.counters["classify_once_ms"] = classify_ms;
  state.counters["lookup_ms"] = lookup / iterations;
  state.counters["combine_ms"] = combine / iterations;
  state.counters["threshold_ms"] = threshold / iterations;
  state.counters["percent_ms"] = percent / iterations;
  state.counters["quantise_ms"] = quantise / iterations;
  state.counters["removed"] = static_cast<double>(removed) / iterations;
  state.counters["total_ms"] = total / iterations;
  state.counters["total_cpu_ms"] = cpu / iterations;
}
BENCHMARK(BM_ReweightCached)->Arg(1000000)->Unit(benchmark::kMillisecond)->MinTime(2.0);

// Times ClassifyOutliers over brushes from `next_brush` (called once per iteration) in the
// session of `state.range(0)` points.
template <typename NextBrush>
void TimeBrushes(benchmark::State& state, NextBrush&& next_brush) {
  const std::size_t n = static_cast<std::size_t>(state.range(0));
  Session& session = *SessionOf(n);
  std::size_t scored = 0;
  std::vector<double> ms, cpu_ms;
  for (auto _ : state) {
    ToolScope scope;
    scope.kind = ToolScope::Kind::kBrush;
    scope.brush.shape = BrushShape::kEllipsoid;
    next_brush(session, &scope.brush);
    session.Read("bench", [&](const SessionView& view) {
      const auto start = Clock::now();
      const double cpu_start = ProcessCpuMs();
      absl::StatusOr<OutlierScores> s =
          ClassifyOutliers(view, ResolveScope(view, scope), BaseOptions());
      const double t = Ms(start);
      cpu_ms.push_back(ProcessCpuMs() - cpu_start);
      state.SetIterationTime(t / 1e3);
      ms.push_back(t);
      if (!s.ok()) {
        state.SkipWithError(s.status().ToString().c_str());
        return;
      }
      scored += s->size();
    });
  }
  std::sort(ms.begin(), ms.end());
  std::sort(cpu_ms.begin(), cpu_ms.end());
  state.counters["points"] =
      static_cast<double>(scored) / static_cast<double>(std::max<std::size_t>(1, ms.size()));
  state.counters["median_ms"] = ms.empty() ? 0.0 : ms[ms.size() / 2];
  state.counters["worst_ms"] = ms.empty() ? 0.0 : ms.back();
  state.counters["median_cpu_ms"] = cpu_ms.empty() ? 0.0 : cpu_ms[cpu_ms.size() / 2];
  state.counters["worst_cpu_ms"] = cpu_ms.empty() ? 0.0 : cpu_ms.back();
}

const Eigen::Vector3d kOrigin(350000.0, 5800000.0, 120.0);

void BM_BrushClassify(benchmark::State& state) {
  // A ball of radius r centred on the unit sphere cuts a cap of area pi r^2: ~10k points.
  const double r = std::sqrt(4.0 * 10000.0 / static_cast<double>(state.range(0)));
  std::mt19937_64 rng(99);
  std::normal_distribution<double> gauss(0.0, 1.0);
  TimeBrushes(state, [&](const Session&, Brush* brush) {
    brush->center = kOrigin + Eigen::Vector3d(gauss(rng), gauss(rng), gauss(rng)).normalized();
    brush->half_extents = Eigen::Vector3d::Constant(r);
  });
}
BENCHMARK(BM_BrushClassify)
    ->Arg(1000000)
    ->UseManualTime()
    ->Iterations(40)
    ->Unit(benchmark::kMillisecond);

// A small brush (radius 0.01) on one of the scattered outliers, as when a user clicks a lone
// point far from the surface: a scope of one or two points whose rows reach far.
void BM_BrushClassifyLoneOutlier(benchmark::State& state) {
  std::vector<Eigen::Vector3d> lone;
  SessionOf(static_cast<std::size_t>(state.range(0)))->Read("bench", [&](const SessionView& view) {
    for (const Eigen::Vector3f& p : view.points.positions()) {
      if (std::abs(p.norm() - 1.0f) > 0.3f && lone.size() < 64) lone.push_back(p.cast<double>());
    }
  });
  std::size_t next = 0;
  TimeBrushes(state, [&](const Session&, Brush* brush) {
    brush->center = kOrigin + lone[next++ % lone.size()];
    brush->half_extents = Eigen::Vector3d::Constant(0.01);
  });
}
BENCHMARK(BM_BrushClassifyLoneOutlier)
    ->Arg(1000000)
    ->UseManualTime()
    ->Iterations(40)
    ->Unit(benchmark::kMillisecond);

// Rows of 16 neighbours as the classifier's consensus scale fits them (relative to the query
// point): the noisy sphere above (spacing of 1M points, sigma 0.002), a quarter with one to
// three cluster mates off the surface, an eighth with the query point off the surface, an
// eighth across a 90-degree crease.
std::vector<std::vector<Eigen::Vector3d>> SampleRows(std::size_t count) {
  std::mt19937_64 rng(77);
  std::normal_distribution<double> gauss(0.0, 1.0);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const double spacing = std::sqrt(4.0 * M_PI / 1e6), sigma = 0.002, radius = 2.3 * spacing;
  std::vector<std::vector<Eigen::Vector3d>> rows(count);
  for (std::vector<Eigen::Vector3d>& row : rows) {
    const Eigen::Vector3d normal = Eigen::Vector3d(gauss(rng), gauss(rng), gauss(rng)).normalized();
    const Eigen::Vector3d e1 = normal.unitOrthogonal(), e2 = normal.cross(e1);
    const double kind = u(rng);
    auto surface = [&](double a, double b) {
      if (kind > 0.875 && a > 0.0) return Eigen::Vector3d(b * e2 + a * normal);  // crease
      const Eigen::Vector3d q = normal + a * e1 + b * e2;                        // sphere
      return Eigen::Vector3d(q.normalized() * (1.0 + sigma * gauss(rng)) - normal);
    };
    Eigen::Vector3d p = surface(0.0, 0.0);
    if (kind > 0.75 && kind <= 0.875) p += (3.0 + 20.0 * u(rng)) * spacing * normal;
    const int mates = kind < 0.25 ? 1 + static_cast<int>(3.0 * u(rng)) : 0;
    for (int j = 0; j < 16; ++j) {
      const double r = radius * std::sqrt(u(rng)), t = 2.0 * M_PI * u(rng);
      Eigen::Vector3d q = surface(r * std::cos(t), r * std::sin(t));
      if (j < mates) q += (4.0 + 6.0 * u(rng)) * sigma * normal;
      row.push_back(q - p);
    }
  }
  return rows;
}

// One robust row fit (the consensus scale's FitRowRobust) per row of SampleRows: arg 0 the
// generic path (FitPlane / FitPlaneWeighted), arg 1 the dispatcher (the fixed-size kernel,
// the generic path for the rows it declines), arg 2 all rows through FitRowsRobust (four at
// a time where the processor has AVX2). ns_per_row is CPU time; fast_fraction the share of
// rows the kernel took.
void BM_RowFit(benchmark::State& state) {
  static const std::vector<std::vector<Eigen::Vector3d>> rows = SampleRows(4096);
  const int mode = static_cast<int>(state.range(0));
  const float magnitude = 1.0f;
  std::size_t taken = 0;
  for (const auto& row : rows) {
    row_fit::RobustRowFit out;
    taken += row_fit::TryFitRowRobustFast(row, magnitude, &out) ? 1 : 0;
  }
  std::vector<std::span<const Eigen::Vector3d>> spans(rows.begin(), rows.end());
  const std::vector<float> magnitudes(rows.size(), magnitude);
  std::vector<row_fit::RobustRowFit> fits(rows.size());
  double sink = 0.0;
  for (auto _ : state) {
    if (mode == 2) {
      row_fit::FitRowsRobust(spans, magnitudes, fits);
      for (const row_fit::RobustRowFit& fit : fits) sink += fit.d + fit.noise;
    } else {
      for (const auto& row : rows) {
        const row_fit::RobustRowFit fit = mode == 1 ? row_fit::FitRowRobust(row, magnitude)
                                                    : row_fit::FitRowRobustGeneric(row, magnitude);
        sink += fit.d + fit.noise;
      }
    }
    benchmark::DoNotOptimize(sink);
  }
  state.SetItemsProcessed(state.iterations() * static_cast<std::int64_t>(rows.size()));
  state.counters["ns_per_row"] = benchmark::Counter(
      static_cast<double>(state.iterations() * static_cast<std::int64_t>(rows.size())),
      benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
  state.counters["fast_fraction"] = static_cast<double>(taken) / static_cast<double>(rows.size());
}
BENCHMARK(BM_RowFit)->ArgName("path")->Arg(0)->Arg(1)->Arg(2);

}  // namespace
}  // namespace scanclean
