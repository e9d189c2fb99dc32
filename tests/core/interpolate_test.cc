#include "server/core/interpolate.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "server/core/edit.h"

namespace scanclean {
namespace {

// A set with every optional column and two extra scalars: a float one and an integer one.
PointSet RichSet() {
  PointSet set;
  set.EnableNormals();
  set.EnableColors();
  set.EnableRadii();
  EXPECT_TRUE(set.AddAttribute({"gps_time", ScalarType::kFloat64}).ok());
  EXPECT_TRUE(set.AddAttribute({"classification", ScalarType::kUInt8}).ok());
  return set;
}

Slot AddRich(PointSet* set, const Eigen::Vector3f& p, Rgba color, float radius, double time,
             double cls) {
  const Slot s = set->Add(p);
  set->mutable_colors()[s] = color;
  set->mutable_radii()[s] = radius;
  set->mutable_attribute(0)[s] = time;
  set->mutable_attribute(1)[s] = cls;
  return s;
}

Neighbor At(const PointSet& set, Slot slot, const Eigen::Vector3f& x) {
  return Neighbor{slot, (set.positions()[slot] - x).squaredNorm()};
}

TEST(InterpolateTest, InverseDistanceWeights) {
  PointSet set = RichSet();
  const Eigen::Vector3f x(0, 0, 0);
  // d = 1 and d = 3: weights ~1 and ~1/3, so the first source carries 3/4.
  const Slot a = AddRich(&set, {1, 0, 0}, Rgba{0, 0, 0, 255}, 1.0f, 10.0, 2);
  const Slot b = AddRich(&set, {0, 3, 0}, Rgba{255, 100, 40, 255}, 5.0f, 30.0, 6);
  const std::vector<Neighbor> nbrs = {At(set, b, x), At(set, a, x)};
  PointBatch batch = MakeBatchFor(set, 1);
  AppendInterpolated(set, nbrs, x, Eigen::Vector3f(0, 0, 1), &batch);
  ASSERT_EQ(batch.size(), 1u);
  EXPECT_EQ(batch.ids[0], kInvalidPointId);
  EXPECT_EQ(batch.positions[0], x);
  EXPECT_EQ(batch.normals[0], Eigen::Vector3f(0, 0, 1));
  // 255 / 4 = 63.75 -> 64; 100 / 4 = 25; 40 / 4 = 10.
  EXPECT_EQ(batch.colors[0], (Rgba{64, 25, 10, 255}));
  EXPECT_NEAR(batch.radii[0], 0.75f * 1.0f + 0.25f * 5.0f, 1e-5f);
  EXPECT_NEAR(batch.attributes[0][0], 0.75 * 10.0 + 0.25 * 30.0, 1e-5);
  // The integer attribute is the nearest neighbour's, never a blend.
  EXPECT_EQ(batch.attributes[1][0], 2.0);
}

TEST(InterpolateTest, MatchesBruteForceFormula) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> coord(-1.0f, 1.0f);
  std::uniform_int_distribution<int> channel(0, 255);
  PointSet set = RichSet();
  for (int i = 0; i < 40; ++i) {
    AddRich(&set, {coord(rng), coord(rng), coord(rng)},
            Rgba{static_cast<std::uint8_t>(channel(rng)), static_cast<std::uint8_t>(channel(rng)),
                 static_cast<std::uint8_t>(channel(rng)), static_cast<std::uint8_t>(channel(rng))},
            std::abs(coord(rng)), coord(rng), channel(rng) % 10);
  }
  for (int trial = 0; trial < 20; ++trial) {
    const Eigen::Vector3f x(coord(rng), coord(rng), coord(rng));
    std::vector<Neighbor> nbrs;
    for (Slot s = 0; s < set.slot_count(); s += 3) nbrs.push_back(At(set, s, x));
    double dmax = 0.0;
    for (const Neighbor& n : nbrs) dmax = std::max(dmax, std::sqrt(double{n.dist2}));
    double wsum = 0.0, g = 0.0, r = 0.0, t = 0.0;
    Slot nearest = nbrs[0].slot;
    float best = nbrs[0].dist2;
    for (const Neighbor& n : nbrs) {
      const double w = 1.0 / (std::sqrt(double{n.dist2}) + 1e-6 * dmax);
      wsum += w;
      g += w * set.colors()[n.slot].g;
      r += w * set.radii()[n.slot];
      t += w * set.attribute(0)[n.slot];
      if (n.dist2 < best) best = n.dist2, nearest = n.slot;
    }
    PointBatch batch = MakeBatchFor(set, 1);
    AppendInterpolated(set, nbrs, x, Eigen::Vector3f(1, 0, 0), &batch);
    EXPECT_EQ(batch.colors[0].g, static_cast<int>(std::lround(g / wsum)));
    EXPECT_NEAR(batch.radii[0], r / wsum, 1e-5);
    EXPECT_NEAR(batch.attributes[0][0], t / wsum, 1e-9);
    EXPECT_EQ(batch.attributes[1][0], set.attribute(1)[nearest]);
  }
}

TEST(InterpolateTest, CoincidentNeighbourDominates) {
  PointSet set = RichSet();
  const Eigen::Vector3f x(0.5f, 0.5f, 0.5f);
  const Slot on = AddRich(&set, x, Rgba{10, 20, 30, 40}, 2.0f, 7.0, 3);
  const Slot far = AddRich(&set, {1.5f, 0.5f, 0.5f}, Rgba{250, 250, 250, 250}, 9.0f, 99.0, 8);
  const std::vector<Neighbor> nbrs = {At(set, far, x), At(set, on, x)};
  PointBatch batch = MakeBatchFor(set, 1);
  AppendInterpolated(set, nbrs, x, Eigen::Vector3f::UnitZ(), &batch);
  EXPECT_EQ(batch.colors[0], (Rgba{10, 20, 30, 40}));
  EXPECT_NEAR(batch.radii[0], 2.0f, 1e-4f);
  EXPECT_NEAR(batch.attributes[0][0], 7.0, 1e-3);
  EXPECT_EQ(batch.attributes[1][0], 3.0);
}

TEST(InterpolateTest, AllCoincidentWeighEqually) {
  PointSet set = RichSet();
  const Eigen::Vector3f x(1, 1, 1);
  const Slot a = AddRich(&set, x, Rgba{0, 0, 0, 0}, 1.0f, 0.0, 5);
  const Slot b = AddRich(&set, x, Rgba{100, 200, 50, 255}, 3.0f, 4.0, 4);
  const std::vector<Neighbor> nbrs = {At(set, b, x), At(set, a, x)};
  PointBatch batch = MakeBatchFor(set, 1);
  AppendInterpolated(set, nbrs, x, Eigen::Vector3f::UnitZ(), &batch);
  EXPECT_EQ(batch.colors[0], (Rgba{50, 100, 25, 128}));
  EXPECT_FLOAT_EQ(batch.radii[0], 2.0f);
  EXPECT_DOUBLE_EQ(batch.attributes[0][0], 2.0);
  EXPECT_EQ(batch.attributes[1][0], 5.0);  // tie: the lower slot
}

TEST(InterpolateTest, NoNeighboursGivesDefaults) {
  PointSet set = RichSet();
  AddRich(&set, {0, 0, 0}, Rgba{1, 2, 3, 4}, 1.0f, 1.0, 1);
  PointBatch batch = MakeBatchFor(set, 2);
  AppendInterpolated(set, {}, Eigen::Vector3f(2, 0, 0), Eigen::Vector3f::UnitX(), &batch);
  ASSERT_EQ(batch.size(), 1u);
  EXPECT_EQ(batch.colors[0], Rgba{});
  EXPECT_EQ(batch.radii[0], 0.0f);
  EXPECT_EQ(batch.attributes[0][0], 0.0);
  EXPECT_EQ(batch.attributes[1][0], 0.0);
  EXPECT_EQ(batch.normals[0], Eigen::Vector3f::UnitX());
}

TEST(InterpolateTest, SkipsErasedAndNonFiniteNeighbours) {
  PointSet set = RichSet();
  const Eigen::Vector3f x(0, 0, 0);
  const Slot keep = AddRich(&set, {1, 0, 0}, Rgba{10, 10, 10, 10}, 1.0f, 1.0, 1);
  const Slot gone = AddRich(&set, {0.1f, 0, 0}, Rgba{200, 200, 200, 200}, 8.0f, 8.0, 8);
  const Slot bad = AddRich(&set, {0.2f, 0, 0}, Rgba{99, 99, 99, 99}, 7.0f, 7.0, 7);
  ASSERT_TRUE(set.Erase(set.id(gone)));
  const std::vector<Neighbor> nbrs = {At(set, gone, x),
                                      {bad, std::nanf("")},
                                      At(set, keep, x),
                                      {static_cast<Slot>(set.slot_count() + 5), 0.0f}};
  PointBatch batch = MakeBatchFor(set, 1);
  AppendInterpolated(set, nbrs, x, Eigen::Vector3f::UnitZ(), &batch);
  EXPECT_EQ(batch.colors[0], (Rgba{10, 10, 10, 10}));
  EXPECT_EQ(batch.attributes[1][0], 1.0);
}

TEST(InterpolateTest, FollowsTheSchema) {
  PointSet set;  // positions only
  const Slot a = set.Add({0, 0, 0});
  PointBatch batch = MakeBatchFor(set, 1);
  AppendInterpolated(set, std::vector<Neighbor>{{a, 0.0f}}, Eigen::Vector3f(0.1f, 0, 0),
                     Eigen::Vector3f::UnitZ(), &batch);
  ASSERT_EQ(batch.size(), 1u);
  EXPECT_EQ(batch.ids.size(), 1u);
  EXPECT_TRUE(batch.normals.empty());
  EXPECT_TRUE(batch.colors.empty());
  EXPECT_TRUE(batch.radii.empty());
  EXPECT_TRUE(batch.attributes.empty());
  // Appending keeps every column aligned.
  AppendInterpolated(set, std::vector<Neighbor>{{a, 0.0f}}, Eigen::Vector3f(0.2f, 0, 0),
                     Eigen::Vector3f::UnitZ(), &batch);
  EXPECT_EQ(batch.size(), 2u);
  EXPECT_EQ(batch.ids.size(), 2u);
}

}  // namespace
}  // namespace scanclean
