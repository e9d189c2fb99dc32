// Outlier preview benchmarks (paper §5.3.4: the user moves sliders over cached criteria):
//  - BM_ReweightCached/<points>: one slider move over a whole-session classification of a
//    noisy unit sphere held in the session's cache: the cached lookup (scope resolution and id
//    check), CombineScores with new weights, the threshold cut, the percent cut and the
//    quantisation of the combined score for the wire. Counters split the parts (ms, mean).
//  - BM_BrushClassify/<points>: a brush-confined classification of ~10k points in that
//    session, as a preview right after an edit (cache miss): scope resolution, the kNN rows
//    over the points near the brush, the four criteria.
// total_ms, total_cpu_ms, median_cpu_ms and worst_cpu_ms are the wall and process CPU times of
// one whole iteration.
// The sessions are built once per size (the 1M-point classification in the fixture takes
// seconds, outside the timed loops).
#include <benchmark/benchmark.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <memory>
#include <random>
#include <vector>

#include <time.h>

#include "server/core/point_set.h"
#include "server/session/outlier_cache.h"
#include "server/session/session.h"
#include "server/tools/outliers.h"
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

void BM_BrushClassify(benchmark::State& state) {
  const std::size_t n = static_cast<std::size_t>(state.range(0));
  Session& session = *SessionOf(n);
  // A ball of radius r centred on the unit sphere cuts a cap of area pi r^2: ~10k points.
  const double r = std::sqrt(4.0 * 10000.0 / static_cast<double>(n));
  const Eigen::Vector3d origin(350000.0, 5800000.0, 120.0);
  std::mt19937_64 rng(99);
  std::normal_distribution<double> gauss(0.0, 1.0);
  std::size_t scored = 0;
  std::vector<double> ms, cpu_ms;
  for (auto _ : state) {
    ToolScope scope;
    scope.kind = ToolScope::Kind::kBrush;
    scope.brush.shape = BrushShape::kEllipsoid;
    scope.brush.center = origin + Eigen::Vector3d(gauss(rng), gauss(rng), gauss(rng)).normalized();
    scope.brush.half_extents = Eigen::Vector3d::Constant(r);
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
BENCHMARK(BM_BrushClassify)
    ->Arg(1000000)
    ->UseManualTime()
    ->Iterations(40)
    ->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace scanclean

BENCHMARK_MAIN();
