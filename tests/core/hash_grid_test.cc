#include "server/core/hash_grid.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <random>
#include <set>
#include <span>
#include <vector>

#include "server/core/cell_size.h"
#include "server/core/kd_index.h"
#include "server/core/spatial_order.h"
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
        ASSERT_TRUE(
            std::is_sorted(found.begin(), found.end(), [](const Neighbor& a, const Neighbor& b) {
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
  grid.ForEachInBox(
      set, Eigen::AlignedBox3f(Eigen::Vector3f::Constant(-1), Eigen::Vector3f::Constant(1)),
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

// The k-nearest lists equal the kd tree's bit for bit (slots, squared distances, order): the
// outlier preview merges rows from both.
TEST(HashGridTest, KnnListsEqualTheTreesBitForBit) {
  std::mt19937 rng(21);
  std::uniform_real_distribution<float> uni(-1.0f, 1.0f);
  std::vector<Eigen::Vector3f> points;
  for (int i = 0; i < 3000; ++i) {
    // A far-away origin and a coarse lattice part, so that rounding and ties both matter.
    if (i % 3 == 0) {
      points.emplace_back(1000.0f + 0.125f * (i % 17), 250.0f + 0.125f * ((i / 17) % 13), -3.0f);
    } else {
      points.emplace_back(1000.0f + uni(rng), 250.0f + uni(rng), -3.0f + 0.2f * uni(rng));
    }
  }
  const PointSet set = testing::MakeSet(points);
  HashGrid grid(0.15f);
  grid.Build(set);
  KdIndex tree;
  ASSERT_TRUE(tree.Build(points).ok());
  std::vector<Neighbor> found, expected;
  for (int q = 0; q < 600; ++q) {
    const Eigen::Vector3f query =
        q % 2 == 0 ? points[q] : Eigen::Vector3f(1000.0f + uni(rng), 250.0f + uni(rng), -3.0f);
    for (int k : {1, 17, 40}) {
      grid.KnnSearch(set, query, k, INFINITY, &found);
      tree.Knn(query, k, &expected);
      ASSERT_EQ(found.size(), expected.size());
      for (std::size_t j = 0; j < found.size(); ++j) {
        EXPECT_EQ(found[j].slot, expected[j].slot) << q << " " << k << " " << j;
        EXPECT_EQ(found[j].dist2, expected[j].dist2) << q << " " << k << " " << j;
      }
    }
  }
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
  // Cell slack and pool holes stay bounded; ShrinkToFit squeezes them out. (The walk leaves
  // about nine points per cell, so the per-cell records weigh more than in a session grid.)
  EXPECT_LE(static_cast<double>(grid.MemoryBytes()) / set.size(), 25.0);
  ExpectMatchesBruteForce(set, grid, 4);
  grid.ShrinkToFit();
  // (The walk has spread the points over more, emptier cells than at the start.)
  EXPECT_LE(static_cast<double>(grid.MemoryBytes()) / set.size(), 20.0);
  ExpectMatchesBruteForce(set, grid, 5);
}

// --- Wide queries (through the coarse cells) ----------------------------------------------

std::vector<Slot> SortedSlots(const std::vector<Neighbor>& found) {
  std::vector<Slot> slots;
  for (const Neighbor& n : found) slots.push_back(n.slot);
  std::sort(slots.begin(), slots.end());
  return slots;
}

// The live slots within `radius` of `q`, computed as RadiusSearch computes distances.
std::vector<Slot> BruteRadiusSlots(const PointSet& set, const Eigen::Vector3f& q, float radius) {
  std::vector<Slot> out;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s) && SquaredDistance(q, set.positions()[s]) <= radius * radius) {
      out.push_back(s);
    }
  }
  return out;
}

// Checks box, radius and kNN queries of `grid` around each of `centres` against brute force,
// with reaches of 6 to 20 cells (ranges of 13^3 to 41^3 cells, the coarse path) and one
// narrow reach. Compares sets of slots and sorted distances, never the visiting order.
void ExpectWideQueriesMatch(const PointSet& set, const HashGrid& grid,
                            std::span<const Eigen::Vector3f> centres) {
  const float cell = grid.cell_size();
  std::vector<Neighbor> found;
  for (std::size_t i = 0; i < centres.size(); ++i) {
    const Eigen::Vector3f& q = centres[i];
    for (float reach : {0.5f * cell, 6.0f * cell, 11.3f * cell, 20.0f * cell}) {
      grid.RadiusSearch(set, q, reach, &found);
      ASSERT_EQ(SortedSlots(found), BruteRadiusSlots(set, q, reach))
          << "centre " << i << " " << q.transpose() << " radius " << reach;
      // A flat box, a cube and a thin rod.
      const float rod = 0.3f * cell;
      const Eigen::Vector3f half = i % 3 == 0   ? Eigen::Vector3f(reach, 0.6f * reach, 0.1f * reach)
                                   : i % 3 == 1 ? Eigen::Vector3f::Constant(reach)
                                                : Eigen::Vector3f(rod, rod, 2.0f * reach);
      const Eigen::AlignedBox3f box(q - half, q + half);
      std::vector<Slot> got;
      grid.ForEachInBox(set, box, [&](Slot s) { got.push_back(s); });
      std::sort(got.begin(), got.end());
      ASSERT_EQ(got, BruteBox(set, box)) << "centre " << i << " half " << half.transpose();
      for (int k : {1, 17}) {
        grid.KnnSearch(set, q, k, reach, &found);
        ASSERT_EQ(Dists(found), BruteKnn(set, q, k, reach)) << "centre " << i << " k " << k;
      }
    }
  }
}

// `n` points on a noisy unit sphere and `outliers` uniform in [-1.5, 1.5]^3.
std::vector<Eigen::Vector3f> SphereWithOutliers(int n, int outliers, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> gauss(0.0f, 1.0f);
  std::uniform_real_distribution<float> uni(-1.5f, 1.5f);
  std::vector<Eigen::Vector3f> pts;
  for (int i = 0; i < n; ++i) {
    Eigen::Vector3f d(gauss(rng), gauss(rng), gauss(rng));
    pts.push_back(d.normalized() * (1.0f + 0.002f * gauss(rng)));
  }
  for (int i = 0; i < outliers; ++i) pts.emplace_back(uni(rng), uni(rng), uni(rng));
  return pts;
}

// Query centres: the last `outliers` points of the set, some surface points, the origin and
// random places.
std::vector<Eigen::Vector3f> CentresOf(const PointSet& set, int count, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> uni(-1.6f, 1.6f);
  std::vector<Eigen::Vector3f> centres{Eigen::Vector3f::Zero()};
  for (int i = 0; i < count; ++i) {
    const Slot s = static_cast<Slot>(rng() % set.slot_count());
    if (set.is_live(s)) centres.push_back(set.positions()[s]);
    centres.emplace_back(uni(rng), uni(rng), uni(rng));
  }
  return centres;
}

TEST(HashGridWideTest, SurfaceInBigBoxesMatchesBruteForce) {
  const PointSet set = MakeSet(SphereWithOutliers(20000, 200, 1));
  HashGrid grid(0.03f);
  grid.Build(set);
  std::vector<Eigen::Vector3f> centres = CentresOf(set, 25, 2);
  for (Slot s = 20000; s < 20000 + 30; ++s) centres.push_back(set.positions()[s]);  // outliers
  ExpectWideQueriesMatch(set, grid, centres);
  // Boxes across the whole sphere and far beyond it.
  for (float half : {0.7f, 1.2f, 50.0f}) {
    const Eigen::AlignedBox3f box(Eigen::Vector3f(-half, -0.3f, -half),
                                  Eigen::Vector3f(half, 0.4f, half));
    std::vector<Slot> got;
    grid.ForEachInBox(set, box, [&](Slot s) { got.push_back(s); });
    std::sort(got.begin(), got.end());
    EXPECT_EQ(got, BruteBox(set, box)) << half;
  }
}

TEST(HashGridWideTest, FarOutliersMatchBruteForce) {
  // A dense patch and single points far away in every direction, some beyond the packed
  // coordinate range (clamped into the outermost cells).
  std::vector<Eigen::Vector3f> pts = SphereWithOutliers(5000, 0, 3);
  std::mt19937 rng(4);
  std::uniform_real_distribution<float> uni(-1.0f, 1.0f);
  for (float scale : {3.0f, 40.0f, 900.0f, 4.0e4f, 1.0e6f}) {
    for (int i = 0; i < 12; ++i) {
      const Eigen::Vector3f p(uni(rng) * scale, uni(rng) * scale, uni(rng) * scale);
      pts.push_back(p);
      // A small cluster around some of them, a few cells wide.
      if (i % 3 == 0) {
        for (int j = 0; j < 20; ++j)
          pts.push_back(p + 0.1f * Eigen::Vector3f(uni(rng), uni(rng), uni(rng)));
      }
    }
  }
  const PointSet set = MakeSet(pts);
  HashGrid grid(0.02f);
  grid.Build(set);
  std::vector<Eigen::Vector3f> centres;
  for (Slot s = 5000; s < set.slot_count(); s += 3) {
    centres.push_back(set.positions()[s]);
    centres.push_back(set.positions()[s] + Eigen::Vector3f(0.15f, -0.1f, 0.05f));
  }
  ExpectWideQueriesMatch(set, grid, centres);
}

TEST(HashGridWideTest, ClampedExtremeCellsMatchBruteForce) {
  // Cell 1: the packed coordinates end at +-2^20. Points just inside, on and far beyond the
  // last cells, on every axis and at the corners; queries reaching across the boundary from
  // both sides, and from far outside.
  const float edge = static_cast<float>(1 << 20);
  std::vector<Eigen::Vector3f> pts;
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> uni(-12.0f, 12.0f);
  for (float x : {-edge - 3.0e3f, -edge - 2.0f, -edge, -edge + 5.0f, 0.0f, edge - 9.0f, edge - 1.0f,
                  edge, edge + 4.0f, 5.0e7f}) {
    for (float y : {-edge - 1.0f, 0.0f, edge - 0.5f, 1.0e9f}) {
      for (int j = 0; j < 40; ++j) pts.emplace_back(x + uni(rng), y + uni(rng), uni(rng));
    }
  }
  const PointSet set = MakeSet(pts);
  HashGrid grid(1.0f);
  grid.Build(set);
  std::vector<Eigen::Vector3f> centres;
  for (Slot s = 0; s < set.slot_count(); s += 29) centres.push_back(set.positions()[s]);
  for (float x : {-edge - 10.0f, -edge + 3.0f, edge - 4.0f, edge + 10.0f, 1.0e8f}) {
    centres.emplace_back(x, -edge, 0.0f);
    centres.emplace_back(x, edge, 3.0f);
  }
  // Beyond the last cells and off to the side: the clamped cells are nearer than their
  // unclamped bounds (a block pruned by those would lose points).
  for (float x : {-edge - 15.0f, edge + 15.0f}) {
    for (float y : {-14.0f, 14.0f, edge - 14.0f}) {
      for (float z : {0.0f, 13.0f}) centres.emplace_back(x, y, z);
    }
  }
  ExpectWideQueriesMatch(set, grid, centres);
  // A box entirely beyond the key range still finds what is clamped into its cells.
  const Eigen::AlignedBox3f beyond(Eigen::Vector3f(edge + 1.0f, -edge - 5.0e3f, -20.0f),
                                   Eigen::Vector3f(1.0e8f, -edge + 20.0f, 20.0f));
  std::vector<Slot> got;
  grid.ForEachInBox(set, beyond, [&](Slot s) { got.push_back(s); });
  std::sort(got.begin(), got.end());
  EXPECT_EQ(got, BruteBox(set, beyond));
  EXPECT_FALSE(got.empty());
}

TEST(HashGridWideTest, CellsAppearingAndVanishingMatchBruteForce) {
  // Sparse points (about one per cell) that are inserted, erased, moved a few cells and
  // moved far, so that cells and coarse cells keep appearing and vanishing.
  PointSet set = MakeSet(SphereWithOutliers(3000, 300, 6));
  HashGrid grid(0.02f);
  grid.Build(set);
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> uni(-1.5f, 1.5f);
  std::uniform_real_distribution<float> jitter(-0.1f, 0.1f);
  for (int step = 1; step <= 12000; ++step) {
    const int op = static_cast<int>(rng() % 4);
    if (op == 0 || set.size() < 100) {
      const Eigen::Vector3f p(uni(rng), uni(rng), uni(rng));
      grid.Insert(set.Add(p), p);
    } else {
      Slot s;
      do {
        s = static_cast<Slot>(rng() % set.slot_count());
      } while (!set.is_live(s));
      if (op == 1) {
        grid.Erase(s);
        ASSERT_TRUE(set.Erase(set.id(s)));
      } else {
        Eigen::Vector3f& p = set.mutable_positions()[s];
        if (op == 2) {
          p += Eigen::Vector3f(jitter(rng), jitter(rng), jitter(rng));
        } else {
          p = Eigen::Vector3f(uni(rng), uni(rng), uni(rng));
        }
        grid.Move(s, p);
      }
    }
    if (step % 3000 == 0) {
      SCOPED_TRACE(step);
      ExpectWideQueriesMatch(set, grid, CentresOf(set, 15, step));
    }
  }
  ASSERT_EQ(grid.size(), set.size());
  const std::vector<Eigen::Vector3f> centres = CentresOf(set, 20, 8);
  grid.ShrinkToFit();
  {
    SCOPED_TRACE("after ShrinkToFit");
    ExpectWideQueriesMatch(set, grid, centres);
  }
  // Erase most points (most cells vanish), then shrink and query again.
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s) && s % 5 != 0) {
      grid.Erase(s);
      ASSERT_TRUE(set.Erase(set.id(s)));
    }
  }
  {
    SCOPED_TRACE("after erasing most");
    ExpectWideQueriesMatch(set, grid, centres);
  }
  grid.ShrinkToFit();
  {
    SCOPED_TRACE("after erasing most and ShrinkToFit");
    ExpectWideQueriesMatch(set, grid, centres);
  }
  // Build over the (holey) set, then Clear and refill by inserts.
  grid.Build(set);
  {
    SCOPED_TRACE("after Build");
    ExpectWideQueriesMatch(set, grid, centres);
  }
  grid.Clear();
  EXPECT_EQ(grid.cell_count(), 0u);
  std::vector<Neighbor> found;
  grid.RadiusSearch(set, Eigen::Vector3f::Zero(), 2.0f, &found);
  EXPECT_TRUE(found.empty());
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) grid.Insert(s, set.positions()[s]);
  }
  {
    SCOPED_TRACE("after Clear and inserts");
    ExpectWideQueriesMatch(set, grid, centres);
  }
  // A moved-from grid's state lives on in the new one.
  HashGrid moved(std::move(grid));
  SCOPED_TRACE("after a move");
  ExpectWideQueriesMatch(set, moved, centres);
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

// The oracle for EstimateCellSize: the documented samples (every (m / samples)-th finite live
// point in slot order), each with its nearest positive distance by brute force; the first
// `samples` that have one; kCellSizeFactor times their (upper) median.
float BruteCellSize(const PointSet& set, int samples) {
  const auto positions = set.positions();
  std::vector<Slot> finite;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s) && positions[s].allFinite()) finite.push_back(s);
  }
  const std::size_t wanted = static_cast<std::size_t>(samples);
  const std::size_t stride = std::max<std::size_t>(1, finite.size() / wanted);
  std::vector<float> spacing;
  for (std::size_t i = 0; i < finite.size() && spacing.size() < wanted; i += stride) {
    float best = INFINITY;
    for (Slot t : finite) {
      const float d2 = (positions[t] - positions[finite[i]]).squaredNorm();
      if (d2 > 0.0f) best = std::min(best, d2);
    }
    if (best < INFINITY) spacing.push_back(std::sqrt(best));
  }
  if (spacing.empty()) return 1.0f;
  std::nth_element(spacing.begin(), spacing.begin() + spacing.size() / 2, spacing.end());
  Eigen::AlignedBox3f bounds;
  for (Slot s : finite) bounds.extend(positions[s]);
  return std::max(kCellSizeFactor * spacing[spacing.size() / 2],
                  bounds.sizes().maxCoeff() / static_cast<float>(1 << 21));
}

// Every cloud shape the estimate's search has to adapt to: surfaces, volumes, curves, tight
// clusters far apart, heavy duplicates, isolated points next to dense patches.
std::vector<std::pair<const char*, PointSet>> EstimateClouds() {
  std::vector<std::pair<const char*, PointSet>> clouds;
  clouds.emplace_back("surface", Surface(120, 0.01f, 3));
  clouds.emplace_back("uniform volume", MakeSet(MakeCloud(CloudKind::kUniform, 12000, 4)));
  clouds.emplace_back("clusters", MakeSet(MakeCloud(CloudKind::kClustered, 12000, 5)));
  clouds.emplace_back("duplicates", MakeSet(MakeCloud(CloudKind::kDuplicates, 12000, 6)));
  {
    std::mt19937 rng(7);
    std::uniform_real_distribution<float> uni(0.0f, 1.0f);
    PointSet line;
    for (int i = 0; i < 12000; ++i) line.Add(Eigen::Vector3f(uni(rng) * 50.0f, 0.0f, 0.0f));
    clouds.emplace_back("line", std::move(line));
  }
  {
    // A dense patch, a sparse scatter around it and points a long way off (bounds far larger
    // than the spacing).
    std::mt19937 rng(8);
    std::uniform_real_distribution<float> uni(0.0f, 1.0f);
    PointSet mixed;
    for (int i = 0; i < 15000; ++i)
      mixed.Add(Eigen::Vector3f(uni(rng) * 0.05f, uni(rng) * 0.05f, 0));
    for (int i = 0; i < 3000; ++i) mixed.Add(Eigen::Vector3f(uni(rng), uni(rng), uni(rng)));
    for (int i = 0; i < 20; ++i) mixed.Add(Eigen::Vector3f(1000.0f + i, -500.0f, 20.0f * i));
    clouds.emplace_back("dense patch, scatter and far points", std::move(mixed));
  }
  {
    // Each position repeated 40 times, on a line of very uneven spacing.
    PointSet stacked;
    float x = 0.0f;
    for (int i = 0; i < 300; ++i) {
      x += (i % 10 == 0) ? 5.0f : 0.001f * static_cast<float>(1 + i % 7);
      for (int c = 0; c < 40; ++c) stacked.Add(Eigen::Vector3f(x, 1.0f, 2.0f));
    }
    clouds.emplace_back("stacked duplicates", std::move(stacked));
  }
  {
    // A regular grid in scan order, erased in part, with non-finite points.
    PointSet scan;
    for (int i = 0; i < 150; ++i) {
      for (int j = 0; j < 150; ++j) scan.Add(Eigen::Vector3f(i * 0.02f, j * 0.03f, 0.001f * i));
    }
    for (PointId id = 0; id < scan.next_id(); id += 3) scan.Erase(id);
    scan.Add(Eigen::Vector3f(NAN, 0, 0));
    scan.Add(Eigen::Vector3f(0, INFINITY, 0));
    clouds.emplace_back("scan with tombstones and non-finite points", std::move(scan));
  }
  return clouds;
}

TEST(EstimateCellSizeTest, MatchesBruteForceNearestNeighbours) {
  for (const auto& [name, set] : EstimateClouds()) {
    for (int samples : {1, 2, 7, 31, 300, 2048}) {
      EXPECT_FLOAT_EQ(EstimateCellSize(set, samples), BruteCellSize(set, samples))
          << name << ", " << samples << " samples";
    }
  }
}

TEST(EstimateCellSizeTest, IsDeterministic) {
  const PointSet set = MakeSet(MakeCloud(CloudKind::kClustered, 30000, 9));
  const float first = EstimateCellSize(set);
  for (int i = 0; i < 3; ++i) EXPECT_EQ(EstimateCellSize(set), first);
}

// The grid cell of `p` (computed as the grid does).
std::array<long, 3> CellOf(const Eigen::Vector3f& p, float cell) {
  const double inv = 1.0f / cell;
  return {static_cast<long>(std::floor(p.x() * inv)), static_cast<long>(std::floor(p.y() * inv)),
          static_cast<long>(std::floor(p.z() * inv))};
}

// Slots of `order` in cell-major order: each cell's slots form one run.
bool CellsAreContiguous(const PointSet& set, std::span<const Slot> order, float cell) {
  std::set<std::array<long, 3>> finished;
  std::array<long, 3> current{};
  for (std::size_t i = 0; i < order.size(); ++i) {
    const std::array<long, 3> c = CellOf(set.positions()[order[i]], cell);
    if (i > 0 && c != current) {
      if (!finished.insert(current).second) return false;
      if (finished.contains(c)) return false;
    }
    current = c;
  }
  return true;
}

TEST(SpatialSlotOrderTest, IsAPermutationOfTheLiveSlotsWithContiguousCells) {
  PointSet set = Surface(80, 0.01f, 12);  // random order
  for (PointId id = 5; id < set.next_id(); id += 7) set.Erase(id);
  const float cell = 0.05f;
  const std::vector<Slot> order = SpatialSlotOrder(set, cell);
  ASSERT_EQ(order.size(), set.size());
  std::vector<Slot> sorted = order;
  std::sort(sorted.begin(), sorted.end());
  EXPECT_EQ(std::adjacent_find(sorted.begin(), sorted.end()), sorted.end());
  for (Slot s : order) EXPECT_TRUE(set.is_live(s));
  EXPECT_TRUE(CellsAreContiguous(set, order, cell));
  EXPECT_FALSE(CellsAreContiguous(set, set.SlotsInIdOrder(), cell));  // the check can fail
  // Within a cell, slots keep their order.
  for (std::size_t i = 1; i < order.size(); ++i) {
    if (CellOf(set.positions()[order[i]], cell) == CellOf(set.positions()[order[i - 1]], cell)) {
      EXPECT_LT(order[i - 1], order[i]);
    }
  }
}

TEST(SpatialSlotOrderTest, FollowsTheZOrderOfTheCells) {
  // One point per cell on a 4 x 4 x 4 block of cells, inserted in reverse order.
  PointSet set;
  for (int i = 63; i >= 0; --i) {
    set.Add(Eigen::Vector3f(((i >> 0) & 1) + 2 * ((i >> 3) & 1),
                            ((i >> 1) & 1) + 2 * ((i >> 4) & 1),
                            ((i >> 2) & 1) + 2 * ((i >> 5) & 1)) +
            Eigen::Vector3f::Constant(0.5f));
  }
  // Point i (Morton code i) sits in slot 63 - i.
  const std::vector<Slot> order = SpatialSlotOrder(set, 1.0f);
  ASSERT_EQ(order.size(), 64u);
  for (int i = 0; i < 64; ++i) EXPECT_EQ(order[i], static_cast<Slot>(63 - i)) << i;
}

TEST(SpatialSlotOrderTest, EdgeCases) {
  PointSet set;
  EXPECT_TRUE(SpatialSlotOrder(set, 0.1f).empty());
  set.Add(Eigen::Vector3f(NAN, 0, 0));
  set.Add(Eigen::Vector3f(1, 1, 1));
  set.Add(Eigen::Vector3f(-1e30f, 0, 0));  // clamped to the outermost cell
  set.Add(Eigen::Vector3f(1, 1, 1));
  set.Erase(1);
  for (float cell : {0.1f, 0.0f, -1.0f, NAN}) {
    std::vector<Slot> order = SpatialSlotOrder(set, cell);
    std::sort(order.begin(), order.end());
    EXPECT_EQ(order, (std::vector<Slot>{0, 2, 3})) << cell;
  }
}

TEST(SpatialSlotOrderTest, GridOverPermutedSetMatchesBruteForce) {
  for (CloudKind kind : {CloudKind::kUniform, CloudKind::kClustered, CloudKind::kDuplicates}) {
    PointSet set = MakeSet(MakeCloud(kind, 3000, 21));
    const PointSet before = set;
    ASSERT_TRUE(set.Permute(SpatialSlotOrder(set, 0.07f)).ok());
    EXPECT_TRUE(SamePoints(set, before));
    HashGrid grid(0.07f);
    grid.Build(set);
    ExpectMatchesBruteForce(set, grid, 31);
  }
}

}  // namespace
}  // namespace scanclean
