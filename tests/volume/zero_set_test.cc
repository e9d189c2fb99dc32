#include "server/volume/zero_set.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "server/core/kd_index.h"

namespace scanclean {
namespace {

constexpr float kRadius = 0.6f;

// The signed distance to the sphere of radius kRadius around the origin, on a ball of voxels.
DistanceVolume SphereField(float voxel) {
  DistanceVolume volume(voxel);
  EXPECT_TRUE(volume.AddBall(Eigen::Vector3f::Zero(), 1.0f).ok());
  EXPECT_TRUE(volume.Finalize().ok());
  for (std::size_t i = 0; i < volume.size(); ++i) {
    volume.mutable_values()[i] = volume.center(i).norm() - kRadius;
  }
  return volume;
}

// Points scattered near the sphere's cap around +z.
std::vector<Eigen::Vector3f> CapPoints(int n, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-0.15f, 0.15f), h(-0.05f, 0.05f);
  std::vector<Eigen::Vector3f> out;
  for (int i = 0; i < n; ++i) out.emplace_back(u(rng), u(rng), kRadius + h(rng));
  return out;
}

// Coefficient of variation of the nearest-neighbour distances.
double SpacingVariation(const std::vector<Eigen::Vector3f>& pts) {
  KdIndex index;
  EXPECT_TRUE(index.Build(pts).ok());
  std::vector<Neighbor> nn;
  double sum = 0.0, sum2 = 0.0;
  for (const Eigen::Vector3f& p : pts) {
    index.Knn(p, 2, &nn);
    const double d = std::sqrt(nn[1].dist2);
    sum += d;
    sum2 += d * d;
  }
  const double mean = sum / pts.size();
  return std::sqrt(std::max(0.0, sum2 / pts.size() - mean * mean)) / mean;
}

TEST(ZeroSetTest, ProjectionLandsOnTheZeroSetWithItsNormal) {
  const DistanceVolume volume = SphereField(0.02f);
  for (Eigen::Vector3f x : CapPoints(200, 1)) {
    ASSERT_TRUE(ProjectToZeroSet(volume, 8, 0.1f, &x));
    EXPECT_NEAR(x.norm(), kRadius, 2e-4f);
    const Eigen::Vector3f n = ZeroSetNormal(volume, x);
    EXPECT_GT(n.dot(x.normalized()), 0.999f);
  }
  Eigen::Vector3f outside(3, 0, 0);
  EXPECT_FALSE(ProjectToZeroSet(volume, 4, 0.1f, &outside));
  EXPECT_EQ(outside, Eigen::Vector3f(3, 0, 0));
  EXPECT_EQ(ZeroSetNormal(volume, outside), Eigen::Vector3f::Zero());
}

TEST(ZeroSetTest, RelaxationEvensTheSpacingOnTheZeroSetAndKeepsFixedPoints) {
  const DistanceVolume volume = SphereField(0.02f);
  std::vector<Eigen::Vector3f> particles = CapPoints(300, 2);
  for (Eigen::Vector3f& p : particles) ASSERT_TRUE(ProjectToZeroSet(volume, 8, 0.1f, &p));
  const std::vector<Eigen::Vector3f> fixed = {Eigen::Vector3f(0, 0, kRadius)};
  const double before = SpacingVariation(particles);
  ZeroSetRelaxOptions options;
  options.radius = 0.03f;
  options.iterations = 20;
  options.threads = 1;
  std::vector<Eigen::Vector3f> one = particles;
  ASSERT_TRUE(RelaxOnZeroSet(volume, fixed, options, nullptr, &one).ok());
  const double after = SpacingVariation(one);
  EXPECT_LT(after, 0.6 * before) << before << " -> " << after;
  for (const Eigen::Vector3f& p : one) {
    EXPECT_NEAR(p.norm(), kRadius, 1e-3f);
    EXPECT_GT((p - fixed[0]).norm(), 0.3f * options.radius);  // pushed away from the fixed point
  }
  options.threads = 3;
  std::vector<Eigen::Vector3f> three = particles;
  ASSERT_TRUE(RelaxOnZeroSet(volume, fixed, options, nullptr, &three).ok());
  EXPECT_EQ(one, three);
}

TEST(ZeroSetTest, InvalidOptionsAndCancellation) {
  const DistanceVolume volume = SphereField(0.05f);
  std::vector<Eigen::Vector3f> particles = CapPoints(10, 3);
  ZeroSetRelaxOptions bad;
  bad.radius = 0.0f;
  EXPECT_EQ(RelaxOnZeroSet(volume, {}, bad, nullptr, &particles).code(),
            absl::StatusCode::kInvalidArgument);
  bad = {};
  bad.step = 0.9f;
  EXPECT_EQ(RelaxOnZeroSet(volume, {}, bad, nullptr, &particles).code(),
            absl::StatusCode::kInvalidArgument);
  Interrupter cancelled;
  cancelled.Cancel();
  EXPECT_EQ(RelaxOnZeroSet(volume, {}, {}, &cancelled, &particles).code(),
            absl::StatusCode::kCancelled);
}

}  // namespace
}  // namespace scanclean
