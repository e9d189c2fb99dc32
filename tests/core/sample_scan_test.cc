#include "server/core/sample_scan.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <vector>

namespace scanclean {
namespace {

std::vector<double> Labels(const PointSet& set) {
  const int index = set.FindAttribute("label");
  EXPECT_GE(index, 0);
  std::vector<double> out;
  if (index < 0) return out;
  for (Slot s = 0; s < set.slot_count(); ++s) out.push_back(set.attribute(index)[s]);
  return out;
}

TEST(SampleScanTest, SameSeedSameScanOtherSeedOtherScan) {
  SampleScanOptions o;
  o.shape = SampleShape::kTorus;
  o.points = 3000;
  o.noise = 0.002;
  o.uniform_outliers = 0.02;
  o.clustered_outliers = 0.02;
  o.holes = 2;
  o.density_variation = 3.0;
  o.seed = 7;
  absl::StatusOr<PointSet> a = MakeSampleScan(o);
  absl::StatusOr<PointSet> b = MakeSampleScan(o);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_TRUE(SamePoints(*a, *b));
  o.seed = 8;
  absl::StatusOr<PointSet> c = MakeSampleScan(o);
  ASSERT_TRUE(c.ok());
  EXPECT_FALSE(SamePoints(*a, *c, 1e-3f));
}

TEST(SampleScanTest, FixedSeedGivesAKnownFirstPoint) {
  // Pins the variate formulas: a change in the generator shows up here.
  SampleScanOptions o;
  o.points = 10;
  o.seed = 42;
  absl::StatusOr<PointSet> set = MakeSampleScan(o);
  ASSERT_TRUE(set.ok());
  std::mt19937_64 engine(42);
  const double z = -1.0 + 2.0 * static_cast<double>(engine() >> 11) * 0x1.0p-53;
  const double phi = 2.0 * M_PI * static_cast<double>(engine() >> 11) * 0x1.0p-53;
  const double r = std::sqrt(1.0 - z * z);
  const Eigen::Vector3f p = set->positions()[0];
  EXPECT_NEAR(p.x(), r * std::cos(phi), 1e-6);
  EXPECT_NEAR(p.y(), r * std::sin(phi), 1e-6);
  EXPECT_NEAR(p.z(), z, 1e-6);
}

TEST(SampleScanTest, LabelCountsMatchTheOptions) {
  SampleScanOptions o;
  o.shape = SampleShape::kHeightField;
  o.points = 5000;
  o.uniform_outliers = 0.03;
  o.clustered_outliers = 0.05;
  SampleScanReport report;
  absl::StatusOr<PointSet> set = MakeSampleScan(o, &report);
  ASSERT_TRUE(set.ok());
  EXPECT_EQ(report.surface, 5000u);
  EXPECT_EQ(report.scattered_outliers, 150u);
  EXPECT_EQ(report.clustered_outliers, 250u);
  EXPECT_GE(report.clusters, 250u / 25);
  EXPECT_LE(report.clusters, 250u / 5 + 1);
  EXPECT_EQ(set->size(), 5400u);
  std::size_t counts[3] = {0, 0, 0};
  for (double v : Labels(*set)) counts[static_cast<int>(v)]++;
  EXPECT_EQ(counts[kLabelSurface], 5000u);
  EXPECT_EQ(counts[kLabelScatteredOutlier], 150u);
  EXPECT_EQ(counts[kLabelClusteredOutlier], 250u);
  EXPECT_EQ(set->attributes()[0].type, ScalarType::kUInt8);
  EXPECT_TRUE(set->has_colors());
  EXPECT_FALSE(set->has_normals());
}

TEST(SampleScanTest, CleanSphereLiesOnTheSphere) {
  SampleScanOptions o;
  o.points = 4000;
  o.size = 2.5;
  o.center = Eigen::Vector3d(10, -3, 4);
  absl::StatusOr<PointSet> set = MakeSampleScan(o);
  ASSERT_TRUE(set.ok());
  EXPECT_EQ(set->origin(), o.center);
  for (Slot s = 0; s < set->slot_count(); ++s) {
    EXPECT_NEAR((set->ToWorld(set->positions()[s]) - o.center).norm(), 2.5, 1e-5);
  }
}

TEST(SampleScanTest, NoiseSigmaIsAFractionOfTheDiagonal) {
  SampleScanOptions o;
  o.points = 40000;
  o.noise = 0.005;
  SampleScanReport report;
  absl::StatusOr<PointSet> set = MakeSampleScan(o, &report);
  ASSERT_TRUE(set.ok());
  const double sigma = 0.005 * 2.0 * std::sqrt(3.0);
  EXPECT_NEAR(report.noise_sigma, sigma, 1e-12);
  double sum2 = 0.0;
  double sum = 0.0;
  for (Slot s = 0; s < set->slot_count(); ++s) {
    const double d = set->positions()[s].cast<double>().norm() - 1.0;
    sum += d;
    sum2 += d * d;
  }
  const double n = static_cast<double>(set->size());
  EXPECT_NEAR(std::sqrt(sum2 / n), sigma, 0.03 * sigma);
  EXPECT_NEAR(sum / n, 0.0, 5.0 * sigma / std::sqrt(n));
}

TEST(SampleScanTest, TorusPointsSatisfyTheImplicitEquation) {
  SampleScanOptions o;
  o.shape = SampleShape::kTorus;
  o.points = 3000;
  o.normals = true;
  absl::StatusOr<PointSet> set = MakeSampleScan(o);
  ASSERT_TRUE(set.ok());
  ASSERT_TRUE(set->has_normals());
  for (Slot s = 0; s < set->slot_count(); ++s) {
    const Eigen::Vector3d p = set->positions()[s].cast<double>();
    const double ring = std::hypot(p.x(), p.y()) - 1.0;
    EXPECT_NEAR(std::hypot(ring, p.z()), 0.35, 1e-5);
    // The normal points away from the tube's axis circle.
    const Eigen::Vector3d axis_point = Eigen::Vector3d(p.x(), p.y(), 0).normalized();
    EXPECT_GT(set->normals()[s].cast<double>().dot(p - axis_point), 0.0);
  }
}

TEST(SampleScanTest, BlockNormalsPointOutOfTheSolid) {
  SampleScanOptions o;
  o.shape = SampleShape::kBlock;
  o.points = 5000;
  o.normals = true;
  absl::StatusOr<PointSet> set = MakeSampleScan(o);
  ASSERT_TRUE(set.ok());
  const double s = 1.0, h1 = 0.8, h2 = 0.4, c = 0.2, d = 0.6;
  auto inside = [&](const Eigen::Vector3d& p) {
    return std::abs(p.y()) <= d && p.x() >= -s && p.x() <= s && p.z() >= 0 &&
           p.z() <= (p.x() < 0 ? h1 : h2) && p.z() <= h1 - c + (p.x() + s);
  };
  int chamfer = 0;
  for (Slot i = 0; i < set->slot_count(); ++i) {
    const Eigen::Vector3d p = set->positions()[i].cast<double>();
    const Eigen::Vector3d n = set->normals()[i].cast<double>();
    EXPECT_TRUE(inside(p - 1e-3 * n)) << p.transpose();
    EXPECT_FALSE(inside(p + 1e-3 * n)) << p.transpose();
    chamfer += std::abs(n.x() + 0.7071) < 1e-3 && std::abs(n.z() - 0.7071) < 1e-3 ? 1 : 0;
  }
  // The chamfer (0.2 * sqrt 2 by 1.2) holds about 3.8 % of the area (~8.9 units^2).
  EXPECT_GT(chamfer, 100);
  EXPECT_LT(chamfer, 250);
}

TEST(SampleScanTest, DensityFallsAlongX) {
  SampleScanOptions o;
  o.points = 40000;
  o.density_variation = 4.0;
  absl::StatusOr<PointSet> set = MakeSampleScan(o);
  ASSERT_TRUE(set.ok());
  double left = 0, right = 0;
  for (Slot s = 0; s < set->slot_count(); ++s) (set->positions()[s].x() < 0 ? left : right) += 1;
  // On a sphere x is uniform; the kept share is 1 - 0.75 t with t = (x + 1) / 2.
  EXPECT_NEAR(left / right, 0.40625 / 0.21875, 0.08);
}

TEST(SampleScanTest, HolesLeaveEmptyCaps) {
  SampleScanOptions o;
  o.points = 20000;
  o.seed = 3;
  auto empty_caps = [](const PointSet& set) {
    std::mt19937_64 engine(11);
    std::uniform_real_distribution<double> u(-1.0, 1.0);
    int empty = 0;
    for (int trial = 0; trial < 2000; ++trial) {
      Eigen::Vector3d dir(u(engine), u(engine), u(engine));
      if (dir.norm() < 0.1 || dir.norm() > 1.0) continue;
      dir.normalize();
      int count = 0;
      for (Slot s = 0; s < set.slot_count() && count == 0; ++s) {
        count += (set.positions()[s].cast<double>() - dir).norm() < 0.3 ? 1 : 0;
      }
      empty += count == 0 ? 1 : 0;
    }
    return empty;
  };
  absl::StatusOr<PointSet> full = MakeSampleScan(o);
  ASSERT_TRUE(full.ok());
  EXPECT_EQ(empty_caps(*full), 0);
  o.holes = 1;
  o.hole_radius = 0.6;
  absl::StatusOr<PointSet> holed = MakeSampleScan(o);
  ASSERT_TRUE(holed.ok());
  EXPECT_EQ(holed->size(), 20000u);
  EXPECT_GT(empty_caps(*holed), 0);
}

TEST(SampleScanTest, ClustersHoverAboveTheSurface) {
  SampleScanOptions o;
  o.points = 10000;
  o.clustered_outliers = 0.05;
  o.hover_min = 4.0;
  o.hover_max = 6.0;
  o.cluster_spread = 0.3;
  SampleScanReport report;
  absl::StatusOr<PointSet> set = MakeSampleScan(o, &report);
  ASSERT_TRUE(set.ok());
  const std::vector<double> labels = Labels(*set);
  double sum = 0;
  int n = 0;
  for (Slot s = 0; s < set->slot_count(); ++s) {
    if (static_cast<int>(labels[s]) != kLabelClusteredOutlier) continue;
    sum += set->positions()[s].cast<double>().norm() - 1.0;
    ++n;
  }
  ASSERT_EQ(n, 500);
  EXPECT_GT(sum / n, 4.0 * report.spacing * 0.9);
  EXPECT_LT(sum / n, 6.0 * report.spacing * 1.1);
}

TEST(SampleScanTest, InvalidOptionsAreRejected) {
  SampleScanOptions o;
  o.noise = -1;
  EXPECT_EQ(MakeSampleScan(o).status().code(), absl::StatusCode::kInvalidArgument);
  o = {};
  o.cluster_min = 10;
  o.cluster_max = 5;
  EXPECT_EQ(Validate(o).code(), absl::StatusCode::kInvalidArgument);
  o = {};
  o.size = 0;
  EXPECT_EQ(Validate(o).code(), absl::StatusCode::kInvalidArgument);
  o = {};
  o.density_variation = 0.5;
  EXPECT_EQ(Validate(o).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(Validate(SampleScanOptions{}).ok());
}

// Positions are float32: a size or centre float cannot hold would make them infinite.
TEST(SampleScanTest, SizesAndCentresThatOverflowFloatAreRejected) {
  for (const double size : {1e39, 1e20, -1.0, std::numeric_limits<double>::infinity(),
                            std::numeric_limits<double>::quiet_NaN()}) {
    SampleScanOptions o;
    o.size = size;
    o.points = 100;
    EXPECT_EQ(MakeSampleScan(o).status().code(), absl::StatusCode::kInvalidArgument) << size;
  }
  SampleScanOptions o;
  o.center = Eigen::Vector3d(0, 1e39, 0);
  EXPECT_EQ(Validate(o).code(), absl::StatusCode::kInvalidArgument);
  // The largest allowed size still gives finite positions.
  o = {};
  o.size = kMaxSampleSize;
  o.points = 1000;
  o.noise = 0.01;
  o.uniform_outliers = 0.1;
  absl::StatusOr<PointSet> big = MakeSampleScan(o);
  ASSERT_TRUE(big.ok()) << big.status();
  for (Slot s = 0; s < big->slot_count(); ++s) {
    ASSERT_TRUE(big->positions()[s].allFinite()) << s;
  }
}

TEST(SampleScanTest, ShapeNamesRoundTrip) {
  for (SampleShape s : {SampleShape::kSphere, SampleShape::kTorus, SampleShape::kHeightField,
                        SampleShape::kBlock}) {
    SampleShape parsed;
    ASSERT_TRUE(ParseSampleShape(SampleShapeName(s), &parsed));
    EXPECT_EQ(parsed, s);
  }
  SampleShape parsed;
  EXPECT_FALSE(ParseSampleShape("cube", &parsed));
}

TEST(SampleScanTest, EmptyScanIsFine) {
  SampleScanOptions o;
  o.points = 0;
  absl::StatusOr<PointSet> set = MakeSampleScan(o);
  ASSERT_TRUE(set.ok());
  EXPECT_TRUE(set->empty());
}

TEST(DemoScanTest, JunkLiesInTheKnownBoxAndNothingElseSurfaceDoes) {
  SampleScanReport report;
  const PointSet demo = MakeDemoScan(1, &report);
  EXPECT_EQ(demo.size(), report.surface + report.scattered_outliers + report.clustered_outliers);
  const BrushVolume box(DemoJunkBox(), demo.origin());
  const std::vector<double> labels = Labels(demo);
  std::size_t junk_inside = 0, surface_inside = 0, clustered = 0;
  for (Slot s = 0; s < demo.slot_count(); ++s) {
    const bool in = box.Contains(demo.positions()[s]);
    if (static_cast<int>(labels[s]) == kLabelClusteredOutlier) {
      ++clustered;
      junk_inside += in ? 1 : 0;
    }
    if (static_cast<int>(labels[s]) == kLabelSurface) surface_inside += in ? 1 : 0;
  }
  EXPECT_EQ(junk_inside, 3000u);
  EXPECT_GT(clustered, 3000u);
  EXPECT_EQ(surface_inside, 0u);
  EXPECT_TRUE(SamePoints(demo, MakeDemoScan(1)));
  EXPECT_FALSE(SamePoints(demo, MakeDemoScan(2), 1e-3f));
}

}  // namespace
}  // namespace scanclean
