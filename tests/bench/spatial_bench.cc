// Benchmarks of the spatial structures (docs/spatial.md quotes the numbers).
//
//   spatial_bench --benchmark_filter=Knn
//   spatial_bench --benchmark_filter=GridWideBall
//
// The surface: 1M points of a noisy height field, either in raster order (like a scan) or
// shuffled. Arguments: {order (0 raster, 1 shuffled), threads}.
// BM_GridKnnPatch: the 17 nearest of each of the ~30k points of a patch of that surface, by
// a GridKnn over the patch in scan order, each query bounded by the previous one's list (as
// the brush preview's rows are found, docs/benchmarks.md), one thread.
#include <benchmark/benchmark.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <nanoflann.hpp>
#include <random>
#include <vector>

#include "server/core/cell_size.h"
#include "server/core/grid_knn.h"
#include "server/core/hash_grid.h"
#include "server/core/knn_graph.h"
#include "server/core/point_set.h"

namespace scanclean {
namespace {

constexpr int kSide = 1000;  // kSide^2 points
constexpr int kK = 16;

const PointSet& Surface(int order) {
  static std::map<int, PointSet> cache;
  auto it = cache.find(order);
  if (it != cache.end()) return it->second;
  std::mt19937 rng(42);
  std::normal_distribution<float> noise(0.0f, 0.0005f);
  std::uniform_real_distribution<float> jitter(-0.3f, 0.3f);
  const float h = 0.01f;
  std::vector<Eigen::Vector3f> pts;
  pts.reserve(kSide * kSide);
  for (int i = 0; i < kSide; ++i) {
    for (int j = 0; j < kSide; ++j) {
      const float x = (i + jitter(rng)) * h, y = (j + jitter(rng)) * h;
      pts.emplace_back(x, y, 0.5f * std::sin(0.7f * x) * std::cos(0.4f * y) + noise(rng));
    }
  }
  if (order == 1) std::shuffle(pts.begin(), pts.end(), rng);
  PointSet set;
  set.Reserve(pts.size());
  for (const auto& p : pts) set.Add(p);
  return cache.emplace(order, std::move(set)).first->second;
}

std::vector<Slot> AllSlots(const PointSet& set) {
  std::vector<Slot> out(set.slot_count());
  for (Slot s = 0; s < out.size(); ++s) out[s] = s;
  return out;
}

void BM_KnnGraph(benchmark::State& state) {
  const PointSet& set = Surface(static_cast<int>(state.range(0)));
  const std::vector<Slot> slots = AllSlots(set);
  KnnGraphOptions options;
  options.k = kK;
  options.threads = static_cast<int>(state.range(1));
  for (auto _ : state) {
    absl::StatusOr<KnnGraph> graph = BuildKnnGraph(set, slots, options);
    if (!graph.ok()) state.SkipWithError("graph failed");
    benchmark::DoNotOptimize(graph->Neighbors(0).data());
  }
  state.SetItemsProcessed(state.iterations() * static_cast<int64_t>(slots.size()));
}

// The reference: nanoflann written directly, one knnSearch per point in file order.
struct Cloud {
  std::span<const Eigen::Vector3f> pts;
  std::size_t kdtree_get_point_count() const { return pts.size(); }
  float kdtree_get_pt(std::uint32_t i, std::size_t d) const { return pts[i][d]; }
  template <class B>
  bool kdtree_get_bbox(B&) const {
    return false;
  }
};
using PlainTree = nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<float, Cloud>,
                                                      Cloud, 3, std::uint32_t>;

void BM_PlainNanoflann(benchmark::State& state) {
  const PointSet& set = Surface(static_cast<int>(state.range(0)));
  const int threads = static_cast<int>(state.range(1));
  const std::size_t n = set.size();
  for (auto _ : state) {
    // Like the graph, each run produces a fresh n x k table.
    std::vector<std::uint32_t> index(n * kK);
    std::vector<float> dist2(n * kK);
    Cloud cloud{set.positions()};
    PlainTree tree(3, cloud, nanoflann::KDTreeSingleIndexAdaptorParams(10));
    tbb::task_arena arena(threads);
    arena.execute([&] {
      tbb::parallel_for(
          tbb::blocked_range<std::size_t>(0, n, 512),
          [&](const auto& range) {
            std::uint32_t ids[kK + 1];
            float d[kK + 1];
            for (std::size_t i = range.begin(); i != range.end(); ++i) {
              const std::size_t found = tree.knnSearch(set.positions()[i].data(), kK + 1, ids, d);
              // Drop the point itself (first at distance 0), as the graph does.
              for (std::size_t j = 1; j < found; ++j) {
                index[i * kK + j - 1] = ids[j];
                dist2[i * kK + j - 1] = d[j];
              }
            }
          },
          tbb::simple_partitioner());
    });
    benchmark::DoNotOptimize(index.data());
  }
  state.SetItemsProcessed(state.iterations() * static_cast<int64_t>(n));
}

void GraphArgs(benchmark::internal::Benchmark* b) {
  for (int order : {0, 1}) {
    for (int threads : {1, 2}) b->Args({order, threads});
  }
  b->ArgNames({"shuffled", "threads"})->Unit(benchmark::kMillisecond)->Iterations(3)->UseRealTime();
}
BENCHMARK(BM_KnnGraph)->Apply(GraphArgs);
BENCHMARK(BM_PlainNanoflann)->Apply(GraphArgs);

// Hash grid: queries at every 97th point, radius = one cell; memory per point as a counter.
void GridQueries(benchmark::State& state, bool knn) {
  const PointSet& set = Surface(static_cast<int>(state.range(0)));
  HashGrid grid(EstimateCellSize(set));
  grid.Build(set);
  const float radius = grid.cell_size();
  std::vector<Neighbor> found;
  std::size_t i = 0, results = 0;
  for (auto _ : state) {
    const Eigen::Vector3f& q = set.positions()[i];
    if (knn) {
      grid.KnnSearch(set, q, kK, radius, &found);
    } else {
      grid.RadiusSearch(set, q, radius, &found);
    }
    results += found.size();
    i = (i + 97) % set.size();
  }
  state.SetItemsProcessed(state.iterations());
  state.counters["bytes_per_point"] = static_cast<double>(grid.MemoryBytes()) / set.size();
  state.counters["points_per_cell"] = static_cast<double>(set.size()) / grid.cell_count();
  state.counters["results"] = static_cast<double>(results) / state.iterations();
}
void BM_GridRadius(benchmark::State& state) { GridQueries(state, false); }
void BM_GridKnn(benchmark::State& state) { GridQueries(state, true); }
BENCHMARK(BM_GridRadius)->Arg(0)->Arg(1)->ArgName("shuffled");
BENCHMARK(BM_GridKnn)->Arg(0)->Arg(1)->ArgName("shuffled");

void BM_GridKnnPatch(benchmark::State& state) {
  const PointSet& set = Surface(0);
  std::vector<Eigen::Vector3f> patch;
  for (const Eigen::Vector3f& p : set.positions()) {
    if (p.x() < 1.7f && p.y() < 1.7f) patch.push_back(p);
  }
  HashGrid probe(EstimateCellSize(set));
  GridKnn grid;
  grid.Build(patch, probe.cell_size());
  std::vector<Neighbor> found;
  std::size_t resolved = 0;
  for (auto _ : state) {
    resolved = 0;
    // As the preview does: the previous query's list bounds this one's last distance.
    const Eigen::Vector3f* previous = nullptr;
    float reach = 0.0f;
    for (const Eigen::Vector3f& q : patch) {
      float bound = std::numeric_limits<float>::infinity();
      if (previous != nullptr) {
        const float r = (reach + (q - *previous).norm()) * 1.0001f;
        bound = r * r;
      }
      const bool ok = grid.Knn(q, kK + 1, 2, &found, bound);
      resolved += ok ? 1 : 0;
      previous = ok ? &q : nullptr;
      if (ok) reach = std::sqrt(found.back().dist2);
    }
    benchmark::DoNotOptimize(found.data());
  }
  state.SetItemsProcessed(state.iterations() * static_cast<int64_t>(patch.size()));
  state.counters["resolved"] = static_cast<double>(resolved) / static_cast<double>(patch.size());
}
BENCHMARK(BM_GridKnnPatch)->Unit(benchmark::kMillisecond);

void BM_GridBuild(benchmark::State& state) {
  const PointSet& set = Surface(static_cast<int>(state.range(0)));
  HashGrid grid(EstimateCellSize(set));
  for (auto _ : state) grid.Build(set);
  state.SetItemsProcessed(state.iterations() * static_cast<int64_t>(set.size()));
  state.counters["bytes_per_point"] = static_cast<double>(grid.MemoryBytes()) / set.size();
}
BENCHMARK(BM_GridBuild)->Arg(0)->Arg(1)->ArgName("shuffled")->Unit(benchmark::kMillisecond);

void BM_GridMove(benchmark::State& state) {
  PointSet set = Surface(0);
  HashGrid grid(EstimateCellSize(set));
  grid.Build(set);
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> step(-0.01f, 0.01f);
  Slot s = 0;
  for (auto _ : state) {
    Eigen::Vector3f& p = set.mutable_positions()[s];
    p += Eigen::Vector3f(step(rng), step(rng), 0.0f);
    grid.Move(s, p);
    s = (s + 7919) % set.slot_count();
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_GridMove);

// Wide queries on a session-like grid: 1M points of a noisy unit sphere (sigma 0.002) with
// 1 % scattered outliers in [-1.5, 1.5]^3, like outliers_bench. Each query is a ball of
// radius `range(1)` / 1000 around the next outlier, the reach of an outlier's k-NN row: a
// bounding box of many cells of which few are occupied (when the ball reaches the surface).
// Modes (range(0)): 0 ForEachInBox over the ball's bounding box with a distance test (as the
// outlier classifier fetches), 1 RadiusSearch, 2 KnnSearch (k = 17, bounded by the radius),
// 3 RadiusSearch around every 97th surface point instead (dense ranges, for comparison).
const PointSet& SphereWithOutliers() {
  static const PointSet set = [] {
    constexpr std::size_t kPoints = 1000000;
    std::mt19937_64 rng(12345);
    std::normal_distribution<float> gauss(0.0f, 1.0f);
    std::uniform_real_distribution<float> u(-1.5f, 1.5f);
    PointSet s;
    s.Reserve(kPoints);
    const std::size_t outliers = kPoints / 100;
    for (std::size_t i = 0; i + outliers < kPoints; ++i) {
      Eigen::Vector3f d(gauss(rng), gauss(rng), gauss(rng));
      d.normalize();
      s.Add(d * (1.0f + 0.002f * gauss(rng)));
    }
    for (std::size_t i = 0; i < outliers; ++i) s.Add(Eigen::Vector3f(u(rng), u(rng), u(rng)));
    return s;
  }();
  return set;
}

void BM_GridWideBall(benchmark::State& state) {
  const PointSet& set = SphereWithOutliers();
  static const HashGrid grid = [&] {
    HashGrid g(EstimateCellSize(set));
    g.Build(set);
    return g;
  }();
  const int mode = static_cast<int>(state.range(0));
  const float radius = static_cast<float>(state.range(1)) / 1000.0f;
  const auto positions = set.positions();
  const Slot first_outlier = static_cast<Slot>(set.slot_count() - set.slot_count() / 100);
  std::vector<Neighbor> found;
  std::size_t results = 0;
  const Slot first = mode == 3 ? 0 : first_outlier;
  const Slot step = mode == 3 ? 97 : 1;
  const Slot end = mode == 3 ? first_outlier : static_cast<Slot>(set.slot_count());
  Slot s = first;
  for (auto _ : state) {
    const Eigen::Vector3f& q = positions[s];
    if (mode == 0) {
      const Eigen::AlignedBox3f box((q.array() - radius).matrix(), (q.array() + radius).matrix());
      std::size_t n = 0;
      grid.ForEachInBox(set, box, [&](Slot slot) {
        n += (positions[slot] - q).squaredNorm() <= radius * radius ? 1 : 0;
      });
      results += n;
    } else if (mode == 1 || mode == 3) {
      grid.RadiusSearch(set, q, radius, &found);
      results += found.size();
    } else {
      grid.KnnSearch(set, q, 17, radius, &found);
      results += found.size();
    }
    s = s + step < end ? s + step : first;
  }
  state.SetItemsProcessed(state.iterations());
  const double cells_across = 2.0 * radius / grid.cell_size() + 1.0;
  state.counters["box_cells"] = cells_across * cells_across * cells_across;
  state.counters["cell_size"] = grid.cell_size();
  state.counters["results"] = static_cast<double>(results) / state.iterations();
}
BENCHMARK(BM_GridWideBall)
    ->ArgsProduct({{0, 1, 2, 3}, {30, 60, 100, 300}})
    ->ArgNames({"mode", "radius_milli"})
    ->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace scanclean
