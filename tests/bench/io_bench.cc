// Import and export throughput of the point file formats on a generated 1M-point cloud with
// normals and colours. Bytes processed are the file bytes, so the counters read as MB/s.
#include <benchmark/benchmark.h>

#include <cstdint>
#include <random>
#include <span>
#include <string>

#include "server/core/io/point_file.h"
#include "server/core/point_set.h"

namespace scanclean {
namespace {

constexpr std::size_t kPoints = 1'000'000;

const PointSet& Cloud() {
  static const PointSet* cloud = [] {
    auto* set = new PointSet();
    set->EnableNormals();
    set->EnableColors();
    std::mt19937 rng(42);
    std::uniform_real_distribution<float> unit(-1.0f, 1.0f);
    set->Reserve(kPoints);
    for (std::size_t i = 0; i < kPoints; ++i) {
      const Slot s = set->Add(Eigen::Vector3f(unit(rng), unit(rng), unit(rng)));
      set->mutable_normals()[s] = Eigen::Vector3f(unit(rng), unit(rng), unit(rng)).normalized();
      set->mutable_colors()[s] =
          Rgba{static_cast<std::uint8_t>(i), static_cast<std::uint8_t>(i >> 8),
               static_cast<std::uint8_t>(i >> 16), 255};
    }
    return set;
  }();
  return *cloud;
}

// A LAS cloud: PDF 3 with intensity, returns, class and GPS time.
const PointSet& LasCloud() {
  static const PointSet* cloud = [] {
    auto* set = new PointSet(Eigen::Vector3d(637000.0, 850000.0, 400.0));
    set->EnableColors();
    set->AddAttribute({"intensity", ScalarType::kUInt16}).IgnoreError();
    set->AddAttribute({"classification", ScalarType::kUInt8}).IgnoreError();
    set->AddAttribute({"gps_time", ScalarType::kFloat64}).IgnoreError();
    std::mt19937 rng(42);
    std::uniform_real_distribution<float> unit(-500.0f, 500.0f);
    set->Reserve(kPoints);
    for (std::size_t i = 0; i < kPoints; ++i) {
      const Slot s = set->Add(Eigen::Vector3f(unit(rng), unit(rng), 0.1f * unit(rng)));
      set->mutable_attribute(0)[s] = static_cast<double>(i % 4096);
      set->mutable_attribute(1)[s] = static_cast<double>(i % 7);
      set->mutable_attribute(2)[s] = 1.0e5 + 1e-5 * static_cast<double>(i);
    }
    return set;
  }();
  return *cloud;
}

std::span<const std::uint8_t> Bytes(const std::string& s) {
  return {reinterpret_cast<const std::uint8_t*>(s.data()), s.size()};
}

void Import(benchmark::State& state, const PointSet& cloud, PointFormat format, bool binary,
            const char* name) {
  WriteOptions w;
  w.binary = binary;
  const std::string bytes = WritePointBuffer(cloud, format, w).value();
  for (auto _ : state) {
    absl::StatusOr<PointSet> set = ReadPointBuffer(Bytes(bytes), name);
    if (!set.ok() || set->size() != cloud.size()) state.SkipWithError("read failed");
    benchmark::DoNotOptimize(set);
  }
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations() * bytes.size()));
  state.counters["file_MB"] = static_cast<double>(bytes.size()) / 1e6;
}

void Export(benchmark::State& state, const PointSet& cloud, PointFormat format, bool binary) {
  WriteOptions w;
  w.binary = binary;
  std::size_t size = 0;
  for (auto _ : state) {
    absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, format, w);
    if (!bytes.ok()) state.SkipWithError("write failed");
    size = bytes->size();
    benchmark::DoNotOptimize(bytes);
  }
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations() * size));
}

void BM_PlyBinaryImport(benchmark::State& s) {
  Import(s, Cloud(), PointFormat::kPly, true, "b.ply");
}
void BM_PlyAsciiImport(benchmark::State& s) {
  Import(s, Cloud(), PointFormat::kPly, false, "a.ply");
}
void BM_PlyBinaryExport(benchmark::State& s) { Export(s, Cloud(), PointFormat::kPly, true); }
void BM_PlyAsciiExport(benchmark::State& s) { Export(s, Cloud(), PointFormat::kPly, false); }
void BM_PcdBinaryImport(benchmark::State& s) {
  Import(s, Cloud(), PointFormat::kPcd, true, "b.pcd");
}
void BM_LasImport(benchmark::State& s) { Import(s, LasCloud(), PointFormat::kLas, true, "c.las"); }

BENCHMARK(BM_PlyBinaryImport)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_PlyAsciiImport)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_PlyBinaryExport)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_PlyAsciiExport)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_PcdBinaryImport)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_LasImport)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace scanclean

BENCHMARK_MAIN();
