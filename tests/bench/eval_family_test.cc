// The evaluation family's generator: determinism, exact distances to the true surfaces,
// labels and outlier placement, the density ratio and the noise it promises.
#include "tests/bench/eval_family.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numbers>
#include <numeric>
#include <random>
#include <set>
#include <vector>

#include "server/core/kd_index.h"
#include "server/core/sample_scan.h"

namespace scanclean::bench {
namespace {

constexpr std::uint64_t kFamily = 7;  // a tuning seed

FamilyOptions Small(std::size_t points) {
  FamilyOptions o;
  o.min_points = points;
  o.max_points = points;
  return o;
}

// The first member of family kFamily with `shape`.
FamilyMember MemberOf(FamilyShape shape, std::size_t points) {
  for (int i = 0;; ++i) {
    FamilyMember m = DrawFamilyMember(kFamily, i, Small(points));
    if (m.shape == shape) return m;
  }
}

std::vector<FamilyShape> AllShapes() {
  return {FamilyShape::kClosedSmooth, FamilyShape::kClosedBumpy, FamilyShape::kCad,
          FamilyShape::kUrban, FamilyShape::kTwoSheets};
}

TEST(EvalFamilyTest, DrawIsDeterministicAndSpansItsRanges) {
  const FamilyOptions options;
  std::set<int> shapes;
  for (int i = 0; i < 200; ++i) {
    const FamilyMember a = DrawFamilyMember(kFamily, i, options);
    const FamilyMember b = DrawFamilyMember(kFamily, i, options);
    EXPECT_EQ(a.Describe(), b.Describe());
    EXPECT_NE(a.seed, DrawFamilyMember(kFamily + 1, i, options).seed);
    shapes.insert(static_cast<int>(a.shape));
    EXPECT_GE(a.noise, options.min_noise);
    EXPECT_LE(a.noise, options.max_noise);
    EXPECT_GE(a.density_ratio, 1.0);
    EXPECT_LE(a.density_ratio, options.max_density_ratio);
    EXPECT_GE(a.points, options.min_points);
    EXPECT_LE(a.points, options.max_points);
  }
  EXPECT_EQ(shapes.size(), static_cast<std::size_t>(kFamilyShapes));

  const FamilyMember m = MemberOf(FamilyShape::kCad, 3000);
  absl::StatusOr<FamilyCloud> first = MakeFamilyCloud(m);
  absl::StatusOr<FamilyCloud> second = MakeFamilyCloud(m);
  ASSERT_TRUE(first.ok()) << first.status();
  ASSERT_TRUE(second.ok()) << second.status();
  ASSERT_EQ(first->points.size(), second->points.size());
  for (Slot s = 0; s < first->points.slot_count(); ++s) {
    ASSERT_EQ(first->points.positions()[s], second->points.positions()[s]);
  }
}

// The figures in docs/benchmarks.md name the reporting seeds they were drawn from: a seed must
// keep drawing the same members and the same points (fingerprints taken when those figures were
// measured; a change to the generator or its random variates shows here first).
std::uint64_t Fnv1a(std::uint64_t h, const void* data, std::size_t bytes) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (std::size_t i = 0; i < bytes; ++i) h = (h ^ p[i]) * 0x100000001b3ULL;
  return h;
}

TEST(EvalFamilyTest, SeedsKeepDrawingWhatTheyDrew) {
  std::uint64_t members = 0xcbf29ce484222325ULL;
  for (int i = 0; i < 30; ++i) {
    const std::string d = DrawFamilyMember(kFamily, i, FamilyOptions()).Describe();
    members = Fnv1a(members, d.data(), d.size());
  }
  EXPECT_EQ(members, 0x06f5dd4d06047ff0ULL) << std::hex << members;

  const std::vector<std::pair<FamilyShape, std::uint64_t>> clouds = {
      {FamilyShape::kClosedSmooth, 0xef22bd392153813cULL},
      {FamilyShape::kClosedBumpy, 0x21b4bac6e23b5c42ULL},
      {FamilyShape::kCad, 0x64d222cabb49dacbULL},
      {FamilyShape::kUrban, 0x03d103cfa0356e1dULL},
      {FamilyShape::kTwoSheets, 0xa2a209b568f10475ULL}};
  ASSERT_EQ(clouds.size(), AllShapes().size());
  for (const auto& [shape, fingerprint] : clouds) {
    absl::StatusOr<FamilyCloud> cloud = MakeFamilyCloud(MemberOf(shape, 2000));
    ASSERT_TRUE(cloud.ok()) << cloud.status();
    std::uint64_t points = 0xcbf29ce484222325ULL;
    for (Slot s = 0; s < cloud->points.slot_count(); ++s) {
      const Eigen::Vector3f& p = cloud->points.positions()[s];
      points = Fnv1a(points, p.data(), sizeof(float) * 3);
    }
    points = Fnv1a(points, cloud->labels.data(), cloud->labels.size());
    EXPECT_EQ(points, fingerprint)
        << "shape " << static_cast<int>(shape) << ": 0x" << std::hex << points;
  }
}

TEST(EvalFamilyTest, SeedRanges) {
  EXPECT_TRUE(IsTuningSeed(0));
  EXPECT_TRUE(IsTuningSeed(kTuningSeedLimit - 1));
  EXPECT_FALSE(IsTuningSeed(kTuningSeedLimit));
  for (int i = 0; i < 20; ++i) EXPECT_FALSE(IsTuningSeed(FreshReportingSeed()));
}

// Every class: the clean samples lie on the truth, and a sample moved by delta along the true
// normal is delta from it (away from creases and borders, where another part can be nearer).
TEST(EvalFamilyTest, DistancesToTheTrueSurfaceAreExact) {
  for (FamilyShape shape : AllShapes()) {
    SCOPED_TRACE(std::string(FamilyShapeName(shape)));
    absl::StatusOr<FamilyCloud> cloud = MakeFamilyCloud(MemberOf(shape, 6000));
    ASSERT_TRUE(cloud.ok()) << cloud.status();
    const TrueSurface& truth = *cloud->truth;
    std::size_t exact = 0, tested = 0;
    for (std::size_t i = 0; i < cloud->surface_points(); i += 7) {
      const Eigen::Vector3d& q = cloud->clean[i];
      ASSERT_LT(truth.Distance(q), 1e-9 * cloud->diagonal) << i;
      const double delta = 0.3 * cloud->local_spacing[i];
      const Eigen::Vector3d n = truth.Normal(q);
      for (double sign : {-1.0, 1.0}) {
        const double d = truth.Distance(q + sign * delta * n);
        EXPECT_LE(d, delta * (1 + 1e-6));
        exact += std::abs(d - delta) <= 1e-6 * delta ? 1 : 0;
        ++tested;
      }
    }
    // Near creases (cad, urban) and within delta of a border (urban, sheets) another part of
    // the surface can be closer.
    EXPECT_GE(static_cast<double>(exact), 0.9 * static_cast<double>(tested));
  }
}

// The nearest-triangle search is exact: the same distance as trying every triangle, for a
// mesh whose long triangles were split for the search and one that was not.
TEST(EvalFamilyTest, MeshDistanceMatchesBruteForce) {
  // An irregular closed octahedron-like mesh with long thin triangles.
  std::vector<Eigen::Vector3d> v = {{1.3, 0, 0},  {-0.7, 0, 0}, {0, 0.9, 0},
                                    {0, -1.1, 0}, {0, 0, 0.4},  {0.1, 0.2, -1.6}};
  std::vector<MeshSurface::Triangle> t = {{0, 2, 4}, {2, 1, 4}, {1, 3, 4}, {3, 0, 4},
                                          {2, 0, 5}, {1, 2, 5}, {3, 1, 5}, {0, 3, 5}};
  const MeshSurface plain(v, t);
  const MeshSurface split(v, t, {}, 0.05);
  EXPECT_GT(split.triangles(), 100 * plain.triangles());
  EXPECT_NEAR(split.Area(), plain.Area(), 1e-9 * plain.Area());
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-2.0, 2.0);
  for (int i = 0; i < 300; ++i) {
    const Eigen::Vector3d p(u(rng), u(rng), u(rng));
    const double brute = (plain.FootByBruteForce(p) - p).norm();
    EXPECT_NEAR(plain.Distance(p), brute, 1e-12);
    EXPECT_NEAR(split.Distance(p), brute, 1e-9);
    EXPECT_NEAR((split.FootByBruteForce(p) - p).norm(), brute, 1e-9);
  }
}

// The ellipsoid's foot point satisfies the closest-point conditions, and no sample of the
// surface is closer.
TEST(EvalFamilyTest, EllipsoidFootIsTheClosestPoint) {
  const Eigen::Vector3d radii(1.0, 0.6, 0.4);
  const TrueEllipsoid e(radii);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<Eigen::Vector3d> samples;
  for (int i = 0; i < 200000; ++i) {
    Eigen::Vector3d d(u(rng), u(rng), u(rng));
    if (d.norm() < 1e-3) continue;
    samples.push_back(d.normalized().cwiseProduct(radii));
  }
  for (int i = 0; i < 100; ++i) {
    Eigen::Vector3d d(u(rng), u(rng), u(rng));
    const Eigen::Vector3d on = d.normalized().cwiseProduct(radii);
    const Eigen::Vector3d p = on + 0.05 * u(rng) * e.Normal(on);
    const Eigen::Vector3d q = e.Foot(p);
    EXPECT_NEAR(q.cwiseQuotient(radii).squaredNorm(), 1.0, 1e-12);
    const Eigen::Vector3d n = e.Normal(q);
    EXPECT_LT((p - q - (p - q).dot(n) * n).norm(), 1e-10);
    double best = 1e9;
    for (const Eigen::Vector3d& s : samples) best = std::min(best, (s - p).norm());
    EXPECT_LE((p - q).norm(), best + 1e-12);
    EXPECT_GE((p - q).norm(), best - 0.01);  // the samples are dense to about 0.01
  }
}

TEST(EvalFamilyTest, LabelsAndOutlierPlacement) {
  FamilyMember m = MemberOf(FamilyShape::kClosedSmooth, 10000);
  m.uniform_outliers = 0.02;
  m.clustered_outliers = 0.015;
  m.hovering_outliers = 0.03;
  m.sparse_regions = 2;
  absl::StatusOr<FamilyCloud> cloud = MakeFamilyCloud(m);
  ASSERT_TRUE(cloud.ok()) << cloud.status();
  const int label_column = cloud->points.FindAttribute(kSampleLabelAttribute);
  ASSERT_GE(label_column, 0);
  std::vector<std::size_t> count(kFamilyLabels, 0);
  ASSERT_EQ(cloud->labels.size(), cloud->points.size());
  for (std::size_t i = 0; i < cloud->labels.size(); ++i) {
    ASSERT_EQ(cloud->points.attribute(label_column)[i], cloud->labels[i]);
    ++count[cloud->labels[i]];
    EXPECT_EQ(i < cloud->surface_points(), IsSurfaceLabel(cloud->labels[i])) << i;
  }
  EXPECT_EQ(count[kFamilySurface] + count[kFamilySparseSurface], 10000u);
  EXPECT_GT(count[kFamilySparseSurface], 0u);
  EXPECT_EQ(count[kFamilyUniformOutlier], 200u);
  EXPECT_EQ(count[kFamilyClusteredOutlier], 150u);
  EXPECT_EQ(count[kFamilyHoveringOutlier], 300u);
  const TrueSurface& truth = *cloud->truth;
  std::size_t clustered_far = 0, hovering_in_band = 0;
  Eigen::AlignedBox3d box;
  for (const Eigen::Vector3d& q : cloud->clean) box.extend(q);
  const Eigen::Vector3d pad = 0.06 * box.diagonal();
  const Eigen::AlignedBox3d padded(box.min() - pad, box.max() + pad);
  for (std::size_t i = cloud->surface_points(); i < cloud->labels.size(); ++i) {
    const Eigen::Vector3d p = cloud->points.positions()[static_cast<Slot>(i)].cast<double>();
    const double d = truth.Distance(p);
    switch (cloud->labels[i]) {
      case kFamilyUniformOutlier:
        EXPECT_TRUE(padded.contains(p));
        break;
      case kFamilyClusteredOutlier:
        clustered_far += d > 2.5 * cloud->spacing ? 1 : 0;
        break;
      case kFamilyHoveringOutlier: {
        const double h = d / cloud->local_spacing[i];
        hovering_in_band += h > 0.6 && h < 6.0 ? 1 : 0;
        break;
      }
      default:
        ADD_FAILURE() << "label " << int{cloud->labels[i]};
    }
  }
  EXPECT_GE(clustered_far, 148u);
  EXPECT_GE(hovering_in_band, 295u);
}

// The sampling density over the surface spans the drawn ratio, and the points are as dense as
// the field says: neighbour counts in the densest and the sparsest twentieth.
TEST(EvalFamilyTest, DensityRatioWithinTolerance) {
  for (FamilyShape shape : {FamilyShape::kClosedSmooth, FamilyShape::kTwoSheets}) {
    SCOPED_TRACE(std::string(FamilyShapeName(shape)));
    FamilyMember m = MemberOf(shape, 40000);
    m.density_ratio = 8.0;
    m.noise = 0.0;
    m.sparse_regions = 0;
    absl::StatusOr<FamilyCloud> cloud = MakeFamilyCloud(m);
    ASSERT_TRUE(cloud.ok()) << cloud.status();
    const auto [lo, hi] = std::minmax_element(cloud->density.begin(), cloud->density.end());
    EXPECT_LE(*hi / *lo, 8.0 * (1 + 1e-9));
    EXPECT_GE(*hi / *lo, 7.0);
    std::vector<Eigen::Vector3f> clean;
    for (const Eigen::Vector3d& q : cloud->clean) clean.push_back(q.cast<float>());
    KdIndex index;
    ASSERT_TRUE(index.Build(clean).ok());
    std::vector<std::size_t> order(clean.size());
    std::iota(order.begin(), order.end(), 0);
    std::sort(order.begin(), order.end(),
              [&](std::size_t a, std::size_t b) { return cloud->density[a] < cloud->density[b]; });
    // Measured over expected points per area within 3 expected spacings, per group.
    auto measured = [&](std::size_t begin, std::size_t end) {
      double ratio = 0.0;
      std::vector<Neighbor> found;
      int used = 0;
      for (std::size_t k = begin; k < end; k += 5) {
        const std::size_t i = order[k];
        const double r = 3.0 * cloud->local_spacing[i];
        index.Radius(clean[i], static_cast<float>(r), &found);
        const double expected = 1.0 / (cloud->local_spacing[i] * cloud->local_spacing[i]);
        ratio += static_cast<double>(found.size()) / (std::numbers::pi * r * r) / expected;
        ++used;
      }
      return ratio / used;
    };
    const std::size_t tail = clean.size() / 20;
    const double sparse = measured(0, tail);
    const double dense = measured(clean.size() - tail, clean.size());
    EXPECT_NEAR(sparse, 1.0, 0.15);
    EXPECT_NEAR(dense, 1.0, 0.15);
  }
}

// Noise sigma = noise x the local spacing, along the normal or isotropic: the distance to the
// surface in units of sigma has an RMS of 1.
TEST(EvalFamilyTest, NoiseMatchesItsDefinition) {
  for (bool isotropic : {false, true}) {
    FamilyMember m = MemberOf(FamilyShape::kClosedSmooth, 20000);
    m.noise = 0.5;
    m.isotropic_noise = isotropic;
    m.noise_follows_spacing = true;
    m.density_ratio = 4.0;
    absl::StatusOr<FamilyCloud> cloud = MakeFamilyCloud(m);
    ASSERT_TRUE(cloud.ok()) << cloud.status();
    double sum2 = 0.0;
    for (std::size_t i = 0; i < cloud->surface_points(); ++i) {
      const double d = cloud->truth->Distance(cloud->points.positions()[i].cast<double>());
      const double sigma = 0.5 * cloud->local_spacing[i];
      sum2 += (d / sigma) * (d / sigma);
    }
    EXPECT_NEAR(std::sqrt(sum2 / static_cast<double>(cloud->surface_points())), 1.0, 0.04)
        << (isotropic ? "isotropic" : "along the normal");
  }
}

}  // namespace
}  // namespace scanclean::bench
