#include "server/core/splat_radii.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>
#include <vector>

#include "tests/core/spatial_test_clouds.h"

namespace scanclean {
namespace {

std::vector<Slot> AllSlots(const PointSet& set) {
  std::vector<Slot> out(set.slot_count());
  for (Slot s = 0; s < out.size(); ++s) out[s] = s;
  return out;
}

// A side x side grid of spacing h in a tilted plane; `copies` points per grid position.
PointSet Grid(int side, float h, int copies = 1) {
  PointSet set;
  const Eigen::Vector3f u = Eigen::Vector3f(1, 0, 1).normalized();
  const Eigen::Vector3f v(0, 1, 0);
  for (int i = 0; i < side; ++i) {
    for (int j = 0; j < side; ++j) {
      for (int c = 0; c < copies; ++c) set.Add(u * (i * h) + v * (j * h));
    }
  }
  return set;
}

bool Interior(int index, int side, int copies, int margin) {
  const int cell = index / copies;
  const int i = cell / side, j = cell % side;
  return i >= margin && j >= margin && i < side - margin && j < side - margin;
}

TEST(SplatRadiiTest, RegularGridHasAnalyticRadius) {
  const float h = 0.01f;
  const PointSet set = Grid(30, h);
  SplatRadiusOptions options;  // k = 8: 4 at h and 4 at sqrt(2) h
  auto radii = EstimateSplatRadii(set, AllSlots(set), options);
  ASSERT_TRUE(radii.ok()) << radii.status();
  ASSERT_EQ(radii->size(), set.size());
  const float expected8 = (1.0f + std::numbers::sqrt2_v<float>) / 2.0f * h;
  for (std::size_t s = 0; s < radii->size(); ++s) {
    ASSERT_TRUE(std::isfinite((*radii)[s]));
    ASSERT_GT((*radii)[s], 0.0f);
    if (Interior(static_cast<int>(s), 30, 1, 1)) {
      EXPECT_NEAR((*radii)[s], expected8, 1e-5f);
    }
    // Discs of this radius cover the grid without gaps.
    EXPECT_GE((*radii)[s], h / std::numbers::sqrt2_v<float>);
  }
  options.k = 4;
  options.scale = 1.5f;
  radii = EstimateSplatRadii(set, AllSlots(set), options);
  ASSERT_TRUE(radii.ok());
  for (std::size_t s = 0; s < radii->size(); ++s) {
    if (Interior(static_cast<int>(s), 30, 1, 1)) {
      EXPECT_NEAR((*radii)[s], 1.5f * h, 1e-5f);
    }
  }
}

TEST(SplatRadiiTest, DuplicatesDoNotShrinkRadii) {
  const float h = 0.02f;
  const PointSet set = Grid(20, h, 3);
  auto radii = EstimateSplatRadii(set, AllSlots(set), {});
  ASSERT_TRUE(radii.ok());
  const float expected8 = (1.0f + std::numbers::sqrt2_v<float>) / 2.0f * h;
  for (std::size_t s = 0; s < radii->size(); ++s) {
    if (Interior(static_cast<int>(s), 20, 3, 1)) {
      EXPECT_NEAR((*radii)[s], expected8, 1e-5f);
    }
  }
}

TEST(SplatRadiiTest, TinyAndDegenerateSetsGetDefinedValues) {
  PointSet set;
  auto radii = EstimateSplatRadii(set, {}, {});
  ASSERT_TRUE(radii.ok());
  EXPECT_TRUE(radii->empty());

  set.Add(Eigen::Vector3f(0, 0, 0));
  radii = EstimateSplatRadii(set, AllSlots(set), {});
  ASSERT_TRUE(radii.ok());
  EXPECT_EQ((*radii)[0], 0.0f);  // no spacing information at all

  set.Add(Eigen::Vector3f(0.3f, 0, 0));  // k = 8 > n - 1: the mean of what there is
  radii = EstimateSplatRadii(set, AllSlots(set), {});
  ASSERT_TRUE(radii.ok());
  EXPECT_NEAR((*radii)[0], 0.3f, 1e-6f);
  EXPECT_NEAR((*radii)[1], 0.3f, 1e-6f);

  // An all-duplicate cluster takes the median of the others; a NaN point too.
  PointSet mixed = Grid(10, 0.1f);
  for (int i = 0; i < 3; ++i) mixed.Add(Eigen::Vector3f(50, 50, 50));
  mixed.Add(Eigen::Vector3f(NAN, 0, 0));
  SplatRadiusOptions options;
  options.k = 4;
  radii = EstimateSplatRadii(mixed, AllSlots(mixed), options);
  ASSERT_TRUE(radii.ok());
  for (float r : *radii) {
    ASSERT_TRUE(std::isfinite(r));
    EXPECT_GT(r, 0.0f);
  }
  // An isolated point far away: its own (large) spacing, still finite.
  for (std::size_t s = 100; s < 103; ++s) EXPECT_GT((*radii)[s], 10.0f);
  EXPECT_NEAR((*radii)[103], 0.1f, 0.05f);

  PointSet dups;
  for (int i = 0; i < 5; ++i) dups.Add(Eigen::Vector3f(1, 1, 1));
  radii = EstimateSplatRadii(dups, AllSlots(dups), {});
  ASSERT_TRUE(radii.ok());
  for (float r : *radii) EXPECT_EQ(r, 0.0f);
}

TEST(SplatRadiiTest, DeterministicAcrossThreadsAndValidated) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> uni(0.0f, 1.0f);
  PointSet set;
  for (int i = 0; i < 20000; ++i) set.Add(Eigen::Vector3f(uni(rng), uni(rng), 0.1f * uni(rng)));
  SplatRadiusOptions options;
  options.threads = 1;
  auto one = EstimateSplatRadii(set, AllSlots(set), options);
  options.threads = 4;
  auto many = EstimateSplatRadii(set, AllSlots(set), options);
  ASSERT_TRUE(one.ok() && many.ok());
  EXPECT_EQ(*one, *many);

  for (SplatRadiusOptions bad : {SplatRadiusOptions{0, 1.0f, 0}, SplatRadiusOptions{8, 0.0f, 0},
                                 SplatRadiusOptions{8, NAN, 0}, SplatRadiusOptions{8, 1.0f, -1},
                                 SplatRadiusOptions{4096, 1.0f, 0}}) {
    EXPECT_EQ(Validate(bad).code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(EstimateSplatRadii(set, AllSlots(set), bad).status().code(),
              absl::StatusCode::kInvalidArgument);
  }
  const std::vector<Slot> dead{123456};
  EXPECT_EQ(EstimateSplatRadii(set, dead, {}).status().code(), absl::StatusCode::kInvalidArgument);
  Interrupter interrupter;
  interrupter.Cancel();
  EXPECT_EQ(EstimateSplatRadii(set, AllSlots(set), {}, &interrupter).status().code(),
            absl::StatusCode::kCancelled);
}

}  // namespace
}  // namespace scanclean
