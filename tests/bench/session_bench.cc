// Session benchmarks:
//  - BM_SessionResidentMemory: resident bytes per point of a 2M-point session with positions,
//    normals, colours and radii (RSS from /proc/self/statm before and after building it);
//  - BM_EraseStroke/<points>/<store>: one eraser stroke (brush scope resolution, tool and
//    Session::Apply, plus the SQLite journal when store = 1) on a brush holding ~10k points of
//    a noisy unit sphere with 200k or 2M points. Each stroke is undone outside the timed
//    region, so every iteration erases from the same full surface. Counters: median_ms, p99_ms
//    and worst_ms (wall), stroke_cpu_ms (thread CPU time of the stroke, mean, including the
//    amortised tombstone compaction), tool_ms (scope resolution + eraser only);
//  - BM_CreateSession/<points>: Session::Create (in memory) over a noisy unit sphere in random
//    order, i.e. the cell-size estimate, the spatial slot order and the grid build; counter
//    estimate_ms is EstimateCellSize alone on the same points.
// Environment: SCANCLEAN_BENCH_CELL_FACTOR (the grid's cell factor), SCANCLEAN_BENCH_SNAPSHOT_EVERY
// (deltas between journal snapshots, default 512), SCANCLEAN_BENCH_CHECKPOINT_PAGES (write-ahead
// log pages before a checkpoint, default 4096).
#include <benchmark/benchmark.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <memory>
#include <random>
#include <vector>

#include "server/core/cell_size.h"
#include "server/core/hash_grid.h"
#include "server/core/memory.h"
#include "server/core/point_set.h"
#include "server/session/session.h"
#include "server/session/session_manager.h"
#include "server/tools/registry.h"

namespace scanclean {
namespace {

constexpr int kBrushPoints = 10000;

// CPU time of the calling thread (robust against other processes sharing the cores).
double ThreadCpuSeconds() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

// `n` points on the unit sphere with Gaussian radial noise (sigma 0.002), with normals,
// colours and radii, fixed seed.
PointSet NoisySphere(std::size_t n) {
  std::mt19937_64 rng(12345);
  std::normal_distribution<float> gauss(0.0f, 1.0f);
  PointSet set(Eigen::Vector3d(350000.0, 5800000.0, 120.0));
  set.EnableNormals();
  set.EnableColors();
  set.EnableRadii();
  set.Reserve(n);
  const float spacing = std::sqrt(4.0f * 3.14159265f / static_cast<float>(n));
  for (std::size_t i = 0; i < n; ++i) {
    Eigen::Vector3f d(gauss(rng), gauss(rng), gauss(rng));
    d.normalize();
    const Slot s = set.Add(d * (1.0f + 0.002f * gauss(rng)));
    set.mutable_normals()[s] = d;
    set.mutable_colors()[s] = Rgba{static_cast<std::uint8_t>(i), 128, 64, 255};
    set.mutable_radii()[s] = spacing;
  }
  return set;
}

void BM_SessionResidentMemory(benchmark::State& state) {
  const std::size_t n = static_cast<std::size_t>(state.range(0));
  for (auto _ : state) {
    const std::size_t before = ResidentMemoryBytes();
    std::unique_ptr<Session> session = Session::Create("s-bench", "bench", NoisySphere(n));
    const std::size_t after = ResidentMemoryBytes();
    state.counters["rss_bytes_per_point"] =
        static_cast<double>(after - before) / static_cast<double>(n);
    state.counters["accounted_bytes_per_point"] =
        static_cast<double>(session->MemoryBytes()) / static_cast<double>(n);
  }
}
BENCHMARK(BM_SessionResidentMemory)->Arg(2000000)->Iterations(1)->Unit(benchmark::kMillisecond);

void BM_CreateSession(benchmark::State& state) {
  const std::size_t n = static_cast<std::size_t>(state.range(0));
  const PointSet points = NoisySphere(n);
  double estimate_seconds = 0.0;
  for (auto _ : state) {
    state.PauseTiming();
    PointSet copy = points;
    state.ResumeTiming();
    std::unique_ptr<Session> session = Session::Create("s-bench", "bench", std::move(copy));
    benchmark::DoNotOptimize(session.get());
    state.PauseTiming();
    const auto start = std::chrono::steady_clock::now();
    benchmark::DoNotOptimize(EstimateCellSize(points));
    estimate_seconds +=
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    session.reset();
    state.ResumeTiming();
  }
  state.counters["estimate_ms"] =
      estimate_seconds * 1e3 / static_cast<double>(std::max<std::int64_t>(1, state.iterations()));
}
BENCHMARK(BM_CreateSession)->Arg(1500000)->Iterations(3)->Unit(benchmark::kMillisecond);

struct Fixture {
  std::string dir;
  std::unique_ptr<SessionManager> manager;
  std::shared_ptr<Session> session;
  ~Fixture() {
    session.reset();
    manager.reset();
    if (!dir.empty()) std::filesystem::remove_all(dir);
  }
};

Fixture* GetFixture(std::size_t n, bool store) {
  static std::map<std::pair<std::size_t, bool>, std::unique_ptr<Fixture>> fixtures;
  auto& slot = fixtures[{n, store}];
  if (slot) return slot.get();
  // One fixture at a time keeps the process small.
  fixtures.clear();
  auto fixture = std::make_unique<Fixture>();
  SessionManager::Options options;
  if (const char* factor = std::getenv("SCANCLEAN_BENCH_CELL_FACTOR")) {
    options.session.grid_cell_factor = std::strtof(factor, nullptr);
  }
  // To tell the journal snapshots and checkpoints apart from the delta's own write.
  if (const char* every = std::getenv("SCANCLEAN_BENCH_SNAPSHOT_EVERY")) {
    options.store.snapshot_every_deltas = std::strtoul(every, nullptr, 10);
  }
  if (const char* pages = std::getenv("SCANCLEAN_BENCH_CHECKPOINT_PAGES")) {
    options.store.checkpoint_pages = std::atoi(pages);
  }
  if (store) {
    fixture->dir = (std::filesystem::temp_directory_path() /
                    ("scanclean_session_bench_" + std::to_string(getpid())))
                       .string();
    std::filesystem::remove_all(fixture->dir);
    options.data_dir = fixture->dir;
  }
  auto manager = SessionManager::Open(options);
  if (!manager.ok()) return nullptr;
  fixture->manager = *std::move(manager);
  auto session = fixture->manager->Create("bench", NoisySphere(n));
  if (!session.ok()) return nullptr;
  fixture->session = *session;
  auto& stored = fixtures[{n, store}];
  stored = std::move(fixture);
  return stored.get();
}

void BM_EraseStroke(benchmark::State& state) {
  const std::size_t n = static_cast<std::size_t>(state.range(0));
  const bool store = state.range(1) != 0;
  Fixture* fixture = GetFixture(n, store);
  if (fixture == nullptr) {
    state.SkipWithError("cannot create the session");
    return;
  }
  Session& session = *fixture->session;
  const Eigen::Vector3d origin(350000.0, 5800000.0, 120.0);
  // A ball of radius r centred on the unit sphere cuts a cap of area pi r^2.
  const double r = std::sqrt(4.0 * kBrushPoints / static_cast<double>(n));
  std::mt19937_64 rng(99);
  std::normal_distribution<double> gauss(0.0, 1.0);
  std::size_t erased = 0;
  std::vector<double> stroke_ms;
  double worst_ms = 0.0;
  double tool_seconds = 0.0;
  double stroke_cpu_seconds = 0.0;
  for (auto _ : state) {
    const Eigen::Vector3d dir = Eigen::Vector3d(gauss(rng), gauss(rng), gauss(rng)).normalized();
    ToolRequest request;
    request.tool = "erase";
    request.scope.kind = ToolScope::Kind::kBrush;
    request.scope.brush.shape = BrushShape::kEllipsoid;
    request.scope.brush.center = origin + dir;
    request.scope.brush.half_extents = Eigen::Vector3d::Constant(r);
    const double cpu_start = ThreadCpuSeconds();
    const auto start = std::chrono::steady_clock::now();
    absl::StatusOr<ApplyResult> result =
        session.ApplyTool("erase", "bench", [&](const SessionView& view) {
          const auto tool_start = std::chrono::steady_clock::now();
          absl::StatusOr<Edit> edit = RunTool(request, view);
          tool_seconds +=
              std::chrono::duration<double>(std::chrono::steady_clock::now() - tool_start).count();
          return edit;
        });
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    stroke_cpu_seconds += ThreadCpuSeconds() - cpu_start;
    if (!result.ok()) {
      state.SkipWithError(result.status().ToString().c_str());
      return;
    }
    state.SetIterationTime(seconds);
    worst_ms = std::max(worst_ms, seconds * 1e3);
    stroke_ms.push_back(seconds * 1e3);
    erased += result->removed;
    if (!session.Undo("bench").ok()) {
      state.SkipWithError("undo failed");
      return;
    }
  }
  state.counters["points_per_stroke"] =
      static_cast<double>(erased) /
      static_cast<double>(std::max<std::int64_t>(1, state.iterations()));
  state.counters["worst_ms"] = worst_ms;
  if (!stroke_ms.empty()) {
    std::sort(stroke_ms.begin(), stroke_ms.end());
    state.counters["median_ms"] = stroke_ms[stroke_ms.size() / 2];
    state.counters["p99_ms"] = stroke_ms[stroke_ms.size() * 99 / 100];
  }
  state.counters["stroke_cpu_ms"] =
      stroke_cpu_seconds * 1e3 / static_cast<double>(std::max<std::int64_t>(1, state.iterations()));
  state.counters["tool_ms"] =
      tool_seconds * 1e3 / static_cast<double>(std::max<std::int64_t>(1, state.iterations()));
}
BENCHMARK(BM_EraseStroke)
    ->ArgNames({"points", "store"})
    ->Args({200000, 0})
    ->Args({2000000, 0})
    ->Args({200000, 1})
    ->Args({2000000, 1})
    // 1500 strokes and their undos: 3000 journaled deltas, so that the store writes about six
    // journal snapshots (every 512 deltas) while strokes go on.
    ->Iterations(1500)
    ->UseManualTime()
    ->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace scanclean

BENCHMARK_MAIN();
