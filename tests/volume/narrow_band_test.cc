#include "server/volume/narrow_band.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "server/core/kd_index.h"
#include "server/core/point_set.h"

namespace scanclean {
namespace {

// The plane z = 0.013 sampled on a jittered grid of pitch `pitch` over [-1, 1]^2, normals
// `up` (or flipped).
PointSet Plane(float pitch, bool flip) {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<float> jitter(-0.25f * pitch, 0.25f * pitch);
  PointSet set;
  set.EnableNormals();
  for (float x = -1.0f; x <= 1.0f; x += pitch) {
    for (float y = -1.0f; y <= 1.0f; y += pitch) {
      const Slot s = set.Add(Eigen::Vector3f(x + jitter(rng), y + jitter(rng), 0.013f));
      set.mutable_normals()[s] = Eigen::Vector3f(0, 0, flip ? -1.0f : 1.0f);
    }
  }
  return set;
}

std::vector<Slot> AllSlots(const PointSet& set) {
  std::vector<Slot> all;
  for (Slot s = 0; s < set.slot_count(); ++s) all.push_back(s);
  return all;
}

TEST(NarrowBandTest, SignedDistanceToAPlaneAndItsBand) {
  for (bool flip : {false, true}) {
    const PointSet set = Plane(0.02f, flip);
    absl::StatusOr<MlsSurface> surface = MlsSurface::Build(set, AllSlots(set), {});
    ASSERT_TRUE(surface.ok());
    DistanceVolume volume(0.02f);
    ASSERT_TRUE(volume.AddBall(Eigen::Vector3f(0.1f, 0.0f, 0.0f), 0.3f).ok());
    ASSERT_TRUE(volume.Finalize().ok());
    NarrowBandOptions options;
    options.observed_radius = 0.05f;
    absl::StatusOr<NarrowBandReport> report =
        ComputeNarrowBand(*surface, options, nullptr, &volume);
    ASSERT_TRUE(report.ok()) << report.status();
    EXPECT_EQ(report->known + report->unknown, volume.size());
    EXPECT_GT(report->known, 1000u);
    KdIndex index;
    ASSERT_TRUE(index.Build(set.positions()).ok());
    std::vector<Neighbor> nn;
    for (std::size_t i = 0; i < volume.size(); ++i) {
      const Eigen::Vector3f x = volume.center(i);
      index.Knn(x, 1, &nn);
      const bool observed = std::sqrt(nn[0].dist2) <= options.observed_radius;
      ASSERT_EQ(volume.states()[i] == VoxelState::kKnown, observed) << i;
      if (!observed) {
        EXPECT_EQ(volume.values()[i], 0.0f);
        continue;
      }
      const float expected = (x.z() - 0.013f) * (flip ? -1.0f : 1.0f);
      EXPECT_NEAR(volume.values()[i], expected, 1e-4f) << x.transpose();
    }
  }
}

TEST(NarrowBandTest, EmptySurfaceLeavesEverythingUnknown) {
  PointSet empty;
  absl::StatusOr<MlsSurface> surface = MlsSurface::Build(empty, {}, {});
  ASSERT_TRUE(surface.ok());
  DistanceVolume volume(0.1f);
  ASSERT_TRUE(volume.AddBall(Eigen::Vector3f::Zero(), 0.5f).ok());
  ASSERT_TRUE(volume.Finalize().ok());
  absl::StatusOr<NarrowBandReport> report = ComputeNarrowBand(*surface, {}, nullptr, &volume);
  ASSERT_TRUE(report.ok());
  EXPECT_EQ(report->known, 0u);
  EXPECT_EQ(report->unknown, volume.size());
}

TEST(NarrowBandTest, InvalidInput) {
  const PointSet set = Plane(0.1f, false);
  absl::StatusOr<MlsSurface> surface = MlsSurface::Build(set, AllSlots(set), {});
  ASSERT_TRUE(surface.ok());
  DistanceVolume open(0.1f);
  EXPECT_EQ(ComputeNarrowBand(*surface, {}, nullptr, &open).status().code(),
            absl::StatusCode::kFailedPrecondition);
  DistanceVolume volume(0.1f);
  ASSERT_TRUE(volume.AddBall(Eigen::Vector3f::Zero(), 0.3f).ok());
  ASSERT_TRUE(volume.Finalize().ok());
  NarrowBandOptions bad;
  bad.observed_radius = 0.0f;
  EXPECT_EQ(ComputeNarrowBand(*surface, bad, nullptr, &volume).status().code(),
            absl::StatusCode::kInvalidArgument);
  Interrupter cancelled;
  cancelled.Cancel();
  EXPECT_EQ(ComputeNarrowBand(*surface, {}, &cancelled, &volume).status().code(),
            absl::StatusCode::kCancelled);
}

}  // namespace
}  // namespace scanclean
