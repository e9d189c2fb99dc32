// MLS benchmarks (paper §4.2, §5.4), on a 1M-point noisy height field from MakeSampleScan
// (noise 0.05 % of the diagonal, ~0.7 spacings: the regime of mls_eval's scale section) with the
// default MlsOptions (adaptive h):
//  - BM_MlsProject: one MlsSurface::Project of a sample of the set, surface over all points;
//  - BM_SmoothBrush10k: the `smooth` tool (RunTool) over a ball brush holding ~10k points,
//    on a PointView with a hash grid like a session's;
//  - BM_SmoothAll1M: the `smooth` tool over the whole set (one iteration).
// The smoothing benchmarks report process CPU time (all worker threads). Compare CPU time:
// the wall time depends on the load of the machine.
#include <benchmark/benchmark.h>

#include <cmath>
#include <cstddef>
#include <memory>
#include <random>
#include <vector>

#include "server/core/cell_size.h"
#include "server/core/hash_grid.h"
#include "server/core/mls.h"
#include "server/core/point_set.h"
#include "server/core/point_view.h"
#include "server/core/sample_scan.h"
#include "server/core/selection.h"
#include "server/tools/registry.h"

namespace scanclean {
namespace {

constexpr std::size_t kPoints = 1000000;
constexpr double kBrushPoints = 10000.0;

struct Fixture {
  PointSet points;
  HashGrid grid;
  Selection selection;
  SampleScanReport report;

  explicit Fixture(PointSet p, SampleScanReport r)
      : points(std::move(p)), grid(EstimateCellSize(points)), report(r) {
    grid.Build(points);
  }
  PointView view() const { return PointView{points, grid, selection}; }
};

Fixture& GetFixture() {
  static std::unique_ptr<Fixture> fixture = [] {
    SampleScanOptions options;
    options.shape = SampleShape::kHeightField;
    options.points = kPoints;
    options.noise = 0.0005;
    options.colors = false;
    options.seed = 7;
    SampleScanReport report;
    absl::StatusOr<PointSet> set = MakeSampleScan(options, &report);
    if (!set.ok()) std::abort();
    return std::make_unique<Fixture>(*std::move(set), report);
  }();
  return *fixture;
}

std::vector<Slot> LiveSlots(const PointSet& set) {
  std::vector<Slot> slots;
  slots.reserve(set.size());
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) slots.push_back(s);
  }
  return slots;
}

// PCL's search radius at the evaluation's equal neighbourhood (32 samples within
// R = spacing * sqrt(32 / pi)); with cutoff 1 and h = R ours has the same weights in the same
// support (mls_eval's "ours (h = R)").
double SupportRadius() {
  return GetFixture().report.spacing * std::sqrt(32.0 / 3.14159265358979323846);
}

// state.range(0): 0 = the default (adaptive) kernel, 1 = h = R, cutoff 1 (SupportRadius),
// 2 = the same without the cycle stop (MlsOptions::stop_cycles). Counters per projection:
// samples, plane iterations, not converged, and iterations at the cap.
void BM_MlsProject(benchmark::State& state) {
  Fixture& fixture = GetFixture();
  static std::unique_ptr<MlsSurface> surfaces[3];
  std::unique_ptr<MlsSurface>& surface = surfaces[state.range(0)];
  MlsOptions options;
  if (state.range(0) >= 1) {
    options.h = SupportRadius();
    options.cutoff = 1.0;
    options.stop_cycles = state.range(0) == 1;
  }
  if (surface == nullptr) {
    absl::StatusOr<MlsSurface> built =
        MlsSurface::Build(fixture.points, LiveSlots(fixture.points), options);
    if (!built.ok()) std::abort();
    surface = std::make_unique<MlsSurface>(*std::move(built));
  }
  const auto positions = fixture.points.positions();
  std::mt19937_64 rng(3);
  std::vector<Eigen::Vector3f> queries(4096);
  for (Eigen::Vector3f& q : queries) q = positions[rng() % fixture.points.slot_count()];
  std::size_t i = 0;
  double samples = 0.0;
  double iterations = 0.0;
  double not_converged = 0.0;
  double capped = 0.0;
  for (auto _ : state) {
    const MlsProjection p = surface->Project(queries[i++ % queries.size()]);
    benchmark::DoNotOptimize(p.position);
    samples += p.samples;
    iterations += p.iterations;
    not_converged += p.outcome == MlsOutcome::kNotConverged ? 1.0 : 0.0;
    capped += p.iterations == options.max_iterations ? 1.0 : 0.0;
  }
  const double n = static_cast<double>(std::max<std::int64_t>(1, state.iterations()));
  state.counters["samples"] = samples / n;
  state.counters["iterations"] = iterations / n;
  state.counters["not_converged"] = not_converged / n;
  state.counters["capped"] = capped / n;
}
BENCHMARK(BM_MlsProject)->Arg(0)->Arg(1)->Arg(2)->Unit(benchmark::kMicrosecond);

// state.range(0): 0 = the default (adaptive) kernel, 1 = h = R, cutoff 1 (SupportRadius).
void RunSmooth(benchmark::State& state, const ToolScope& scope) {
  Fixture& fixture = GetFixture();
  ToolRequest request;
  request.tool = "smooth";
  request.scope = scope;
  if (state.range(0) == 1) {
    request.params["h"] = std::to_string(SupportRadius());
    request.params["cutoff"] = "1";
  }
  std::size_t moved = 0;
  for (auto _ : state) {
    absl::StatusOr<Edit> edit = RunTool(request, fixture.view());
    if (!edit.ok()) {
      state.SkipWithError(edit.status().ToString().c_str());
      return;
    }
    moved += edit->changed.size();
  }
  state.counters["changed"] = static_cast<double>(moved) /
                              static_cast<double>(std::max<std::int64_t>(1, state.iterations()));
}

void BM_SmoothBrush10k(benchmark::State& state) {
  Fixture& fixture = GetFixture();
  // The height field spans [-1, 1]^2 (size 1): a ball of radius r holds ~pi r^2 / 4 of it.
  const double r = std::sqrt(4.0 * kBrushPoints / (3.14159265358979323846 * kPoints));
  ToolScope scope;
  scope.kind = ToolScope::Kind::kBrush;
  scope.brush.shape = BrushShape::kEllipsoid;
  const auto positions = fixture.points.positions();
  scope.brush.center = fixture.points.origin() + positions[kPoints / 2].cast<double>();
  scope.brush.half_extents = Eigen::Vector3d::Constant(r);
  RunSmooth(state, scope);
}
BENCHMARK(BM_SmoothBrush10k)
    ->Arg(0)
    ->Arg(1)
    ->Unit(benchmark::kMillisecond)
    ->MeasureProcessCPUTime()
    ->UseRealTime();

void BM_SmoothAll1M(benchmark::State& state) {
  ToolScope scope;
  scope.kind = ToolScope::Kind::kAll;
  RunSmooth(state, scope);
}
BENCHMARK(BM_SmoothAll1M)
    ->Arg(0)
    ->Arg(1)
    ->Unit(benchmark::kMillisecond)
    ->Iterations(1)
    ->MeasureProcessCPUTime()
    ->UseRealTime();

}  // namespace
}  // namespace scanclean
