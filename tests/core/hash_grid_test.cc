#include "server/core/hash_grid.h"

#include <algorithm>
#include <cmath>
#include <random>
#include <set>
#include <vector>

#include <gtest/gtest.h>

#include "tests/core/spatial_test_clouds.h"

namespace scanclean {
namespace {

using testing::BruteKnn;
using testing::BruteRadius;
using testing::CloudKind;
using testing::Dists;
using testing::MakeCloud;
using testing::MakeSet;
using testing::SameDistances;

std::vector<float> SortedDists(std::vector<Neighbor> found) {
  std::vector<float> d = Dists(found);
  std::sort(d.begin(), d.end());
  return d;
}

std::vector<Slot> BruteBox(const PointSet& set, const Eigen::AlignedBox3f& box) {
  std::vector<Slot> out;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s) && box.contains(set.positions()[s])) out.push_back(s);
  }
  return out;
}

// Checks radius, kNN and box queries of `grid` against brute force at random places.
void ExpectMatchesBruteForce(const PointSet& set, const HashGrid& grid, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> uni(-0.1f, 1.1f);
  const float cell = grid.cell_size();
  std::vector<Neighbor> found;
  for (int q = 0; q < 60; ++q) {
    const Eigen::Vector3f query(uni(rng), uni(rng), uni(rng));
    for (float radius : {0.0f, 0.4f * cell, cell, 2.5f * cell, 100.0f}) {
      grid.RadiusSearch(set, query, radius, &found);
      EXPECT_EQ(SortedDists(found), BruteRadius(set, query, radius))
          << "radius " << radius << " query " << query.transpose();
      for (const Neighbor& n : found) ASSERT_TRUE(set.is_live(n.slot));
    }
    for (int k : {1, 5, 16}) {
      for (float max_radius : {cell, 3.0f * cell, INFINITY}) {
        grid.KnnSearch(set, query, k, max_radius, &found);
        ASSERT_TRUE(std::is_sorted(found.begin(), found.end(), [](const Neighbor& a, const Neighbor& b) {
          return a.dist2 < b.dist2 || (a.dist2 == b.dist2 && a.slot < b.slot);
        }));
        EXPECT_EQ(Dists(found), BruteKnn(set, query, k, max_radius))
            << "k " << k << " max_radius " << max_radius;
      }
    }
    const Eigen::Vector3f half(0.3f * cell * (q % 7), 0.2f * cell, 1.5f * cell);
    for (const Eigen::AlignedBox3f& box :
         {Eigen::AlignedBox3f(query - half, query + half),
          Eigen::AlignedBox3f(Eigen::Vector3f::Constant(-5), Eigen::Vector3f::Constant(5)),
          Eigen::AlignedBox3f()}) {
      std::vector<Slot> got;
      grid.ForEachInBox(set, box, [&](Slot s) { got.push_back(s); });
      std::sort(got.begin(), got.end());
      EXPECT_EQ(got, BruteBox(set, box));
    }
  }
}

class HashGridCloudTest : public ::testing::TestWithParam<CloudKind> {};

TEST_P(HashGridCloudTest, BuildMatchesBruteForce) {
  const PointSet set = MakeSet(MakeCloud(GetParam(), 3000, 7));
  HashGrid grid(0.07f);
  grid.Build(set);
  EXPECT_EQ(grid.size(), set.size());
  ExpectMatchesBruteForce(set, grid, 11);
}

TEST_P(HashGridCloudTest, RandomInsertEraseMoveMatchesBruteForce) {
  PointSet set = MakeSet(MakeCloud(GetParam(), 1500, 3));
  HashGrid grid(0.05f);
  grid.Build(set);
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> uni(0.0f, 1.0f);
  std::uniform_real_distribution<float> jitter(-0.08f, 0.08f);
  for (int step = 0; step < 6000; ++step) {
    const int op = static_cast<int>(rng() % 3);
    if (op == 0 || set.empty()) {
      const Eigen::Vector3f p(uni(rng), uni(rng), uni(rng));
      const Slot s = set.Add(p);
      grid.Insert(s, p);
    } else {
      // A random live slot.
      Slot s;
      do {
        s = static_cast<Slot>(rng() % set.slot_count());
      } while (!set.is_live(s));
      if (op == 1) {
        grid.Erase(s);
        ASSERT_TRUE(set.Erase(set.id(s)));
      } else {
        Eigen::Vector3f& p = set.mutable_positions()[s];
        p += Eigen::Vector3f(jitter(rng), jitter(rng), jitter(rng));
        grid.Move(s, p);
      }
    }
    if (step % 1500 == 0) ExpectMatchesBruteForce(set, grid, step);
  }
  EXPECT_EQ(grid.size(), set.size());
  for (Slot s = 0; s < set.slot_count(); ++s) EXPECT_EQ(grid.Indexed(s), set.is_live(s));
  ExpectMatchesBruteForce(set, grid, 99);
  grid.ShrinkToFit();
  ExpectMatchesBruteForce(set, grid, 100);
}

INSTANTIATE_TEST_SUITE_P(Clouds, HashGridCloudTest,
                         ::testing::Values(CloudKind::kUniform, CloudKind::kClustered,
                                           CloudKind::kDuplicates));

TEST(HashGridTest, EmptyAndSinglePoint) {
  PointSet set;
  HashGrid grid(0.1f);
  grid.Build(set);
  std::vector<Neighbor> found{{1, 1.0f}};
  grid.RadiusSearch(set, Eigen::Vector3f::Zero(), 1.0f, &found);
  EXPECT_TRUE(found.empty());
  grid.KnnSearch(set, Eigen::Vector3f::Zero(), 3, INFINITY, &found);
  EXPECT_TRUE(found.empty());
  EXPECT_EQ(grid.cell_count(), 0u);

  const Slot s = set.Add(Eigen::Vector3f(0.5f, 0.5f, 0.5f));
  grid.Insert(s, set.positions()[s]);
  grid.KnnSearch(set, Eigen::Vector3f::Zero(), 3, INFINITY, &found);
  ASSERT_EQ(found.size(), 1u);
  EXPECT_EQ(found[0].slot, s);
  EXPECT_FLOAT_EQ(found[0].dist2, 0.75f);
  grid.KnnSearch(set, Eigen::Vector3f::Zero(), 3, 0.5f, &found);
  EXPECT_TRUE(found.empty());
  grid.KnnSearch(set, Eigen::Vector3f::Zero(), 0, INFINITY, &found);
  EXPECT_TRUE(found.empty());
  EXPECT_EQ(grid.cell_count(), 1u);
  grid.Erase(s);
  grid.Erase(s);  // no-op
  EXPECT_EQ(grid.size(), 0u);
  EXPECT_EQ(grid.cell_count(), 0u);
  EXPECT_FALSE(grid.Indexed(s));
  EXPECT_FALSE(grid.Indexed(12345));
}

TEST(HashGridTest, MoveAcrossCellsAndFarAway) {
  PointSet set;
  HashGrid grid(0.1f);
  const Slot a = set.Add(Eigen::Vector3f(0.05f, 0.05f, 0.05f));
  const Slot b = set.Add(Eigen::Vector3f(0.06f, 0.05f, 0.05f));
  grid.Build(set);
  EXPECT_EQ(grid.cell_count(), 1u);
  // Beyond the packed coordinate range (2^20 cells): clamped but still exact.
  const Eigen::Vector3f far(3.0e5f, -2.0e5f, 1.0f);
  set.mutable_positions()[a] = far;
  grid.Move(a, far);
  EXPECT_EQ(grid.cell_count(), 2u);
  std::vector<Neighbor> found;
  grid.RadiusSearch(set, far + Eigen::Vector3f(0.01f, 0, 0), 0.05f, &found);
  ASSERT_EQ(found.size(), 1u);
  EXPECT_EQ(found[0].slot, a);
  grid.RadiusSearch(set, Eigen::Vector3f(0.05f, 0.05f, 0.05f), 0.05f, &found);
  ASSERT_EQ(found.size(), 1u);
  EXPECT_EQ(found[0].slot, b);
  grid.KnnSearch(set, Eigen::Vector3f::Zero(), 2, INFINITY, &found);
  ASSERT_EQ(found.size(), 2u);
  EXPECT_EQ(found[0].slot, b);
  EXPECT_EQ(found[1].slot, a);
}

TEST(HashGridTest, NonFinitePositionsAreNeverReturned) {
  PointSet set;
  set.Add(Eigen::Vector3f(NAN, 0, 0));
  set.Add(Eigen::Vector3f(INFINITY, 0, 0));
  const Slot good = set.Add(Eigen::Vector3f(0, 0, 0));
  HashGrid grid(0.5f);
  grid.Build(set);
  EXPECT_EQ(grid.size(), 3u);
  std::vector<Neighbor> found;
  grid.RadiusSearch(set, Eigen::Vector3f::Zero(), 1e30f, &found);
  ASSERT_EQ(found.size(), 1u);
  EXPECT_EQ(found[0].slot, good);
  grid.KnnSearch(set, Eigen::Vector3f::Zero(), 5, INFINITY, &found);
  ASSERT_EQ(found.size(), 1u);
  grid.RadiusSearch(set, Eigen::Vector3f(NAN, 0, 0), 1.0f, &found);
  EXPECT_TRUE(found.empty());
  int visited = 0;
  grid.ForEachInBox(set, Eigen::AlignedBox3f(Eigen::Vector3f::Constant(-1), Eigen::Vector3f::Constant(1)),
                    [&](Slot) { ++visited; });
  EXPECT_EQ(visited, 1);
}

TEST(HashGridTest, KnnTiesAreBrokenBySlot) {
  PointSet set;
  for (int i = 0; i < 6; ++i) set.Add(Eigen::Vector3f(0.25f, 0.25f, 0.25f));
  HashGrid grid(0.1f);
  grid.Build(set);
  std::vector<Neighbor> found;
  grid.KnnSearch(set, Eigen::Vector3f(0.25f, 0.25f, 0.25f), 4, 1.0f, &found);
  ASSERT_EQ(found.size(), 4u);
  for (int i = 0; i < 4; ++i) EXPECT_EQ(found[i].slot, static_cast<Slot>(i));
}

TEST(HashGridTest, InvalidCellSizeFallsBackToOne) {
  EXPECT_EQ(HashGrid(0.0f).cell_size(), 1.0f);
  EXPECT_EQ(HashGrid(-2.0f).cell_size(), 1.0f);
  EXPECT_EQ(HashGrid(NAN).cell_size(), 1.0f);
  EXPECT_EQ(HashGrid(0.25f).cell_size(), 0.25f);
}

// A noisy height-field surface with spacing `h`, points in random order.
PointSet Surface(int side, float h, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> noise(0.0f, 0.05f * h);
  std::vector<Eigen::Vector3f> pts;
  for (int i = 0; i < side; ++i) {
    for (int j = 0; j < side; ++j) {
      const float x = i * h, y = j * h;
      pts.emplace_back(x, y, 0.2f * std::sin(3.0f * x) * std::cos(2.0f * y) + noise(rng));
    }
  }
  std::shuffle(pts.begin(), pts.end(), rng);
  return MakeSet(pts);
}

TEST(HashGridTest, SessionGridCostsAtMostSixteenBytesPerPoint) {
  const PointSet set = Surface(300, 0.01f, 1);
  HashGrid grid(EstimateCellSize(set));
  grid.Build(set);
  const double per_point = static_cast<double>(grid.MemoryBytes()) / set.size();
  EXPECT_LE(per_point, 16.0) << per_point;
  EXPECT_GE(per_point, 12.0);  // the 8-byte slot record and 4-byte pool entry at least
  // A few tens of points per cell.
  const double per_cell = static_cast<double>(set.size()) / grid.cell_count();
  EXPECT_GT(per_cell, 10.0);
  EXPECT_LT(per_cell, 60.0);
}

TEST(HashGridTest, ChurnKeepsMemoryBounded) {
  PointSet set = Surface(100, 0.01f, 2);
  HashGrid grid(0.05f);
  grid.Build(set);
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> jitter(-0.02f, 0.02f);
  for (int round = 0; round < 20; ++round) {
    for (Slot s = 0; s < set.slot_count(); ++s) {
      Eigen::Vector3f& p = set.mutable_positions()[s];
      p += Eigen::Vector3f(jitter(rng), jitter(rng), 0.0f);
      grid.Move(s, p);
    }
  }
  EXPECT_EQ(grid.size(), set.size());
  // Cell slack and pool holes stay bounded; ShrinkToFit squeezes them out.
  EXPECT_LE(static_cast<double>(grid.MemoryBytes()) / set.size(), 24.0);
  ExpectMatchesBruteForce(set, grid, 4);
  grid.ShrinkToFit();
  // (The walk has spread the points over more, emptier cells than at the start.)
  EXPECT_LE(static_cast<double>(grid.MemoryBytes()) / set.size(), 20.0);
  ExpectMatchesBruteForce(set, grid, 5);
}

TEST(EstimateCellSizeTest, RegularGridGivesFactorTimesSpacing) {
  PointSet set;
  const float h = 0.02f;
  for (int i = 0; i < 50; ++i) {
    for (int j = 0; j < 50; ++j) set.Add(Eigen::Vector3f(i * h, j * h, 0.0f));
  }
  EXPECT_NEAR(EstimateCellSize(set), kCellSizeFactor * h, 1e-5f);
  EXPECT_NEAR(EstimateCellSize(set, 10), kCellSizeFactor * h, 1e-5f);
}

TEST(EstimateCellSizeTest, DuplicatesAreSkipped) {
  PointSet set;
  const float h = 0.02f;
  for (int i = 0; i < 40; ++i) {
    for (int j = 0; j < 40; ++j) {
      for (int copy = 0; copy < 12; ++copy) set.Add(Eigen::Vector3f(i * h, j * h, 0.0f));
    }
  }
  EXPECT_NEAR(EstimateCellSize(set), kCellSizeFactor * h, 1e-5f);
}

TEST(EstimateCellSizeTest, TinyAndDegenerateSets) {
  PointSet set;
  EXPECT_EQ(EstimateCellSize(set), 1.0f);
  set.Add(Eigen::Vector3f(1, 2, 3));
  EXPECT_EQ(EstimateCellSize(set), 1.0f);
  set.Add(Eigen::Vector3f(1, 2, 3));
  EXPECT_EQ(EstimateCellSize(set), 1.0f);  // all duplicates
  set.Add(Eigen::Vector3f(1, 2, 3.5f));
  const float cell = EstimateCellSize(set);
  EXPECT_TRUE(std::isfinite(cell));
  EXPECT_NEAR(cell, kCellSizeFactor * 0.5f, 1e-5f);
  set.Add(Eigen::Vector3f(NAN, 0, 0));
  EXPECT_NEAR(EstimateCellSize(set), kCellSizeFactor * 0.5f, 1e-5f);
}

}  // namespace
}  // namespace scanclean
