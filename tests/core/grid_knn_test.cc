#include "server/core/grid_knn.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "server/core/kd_index.h"
#include "tests/core/spatial_test_clouds.h"

namespace scanclean {
namespace {

using testing::CloudKind;
using testing::MakeCloud;

// Every test runs with the eight-wide scan (where the processor has AVX2) and the four-wide
// one: both must give the tree's answers.
class GridKnnTest : public ::testing::TestWithParam<bool> {
 protected:
  void SetUp() override {
    saved_ = GridKnnWideScan();
    SetGridKnnWideScanForTesting(GetParam());
    if (GetParam() && !GridKnnWideScan()) GTEST_SKIP() << "no AVX2 on this processor";
  }
  void TearDown() override { SetGridKnnWideScanForTesting(saved_); }

 private:
  bool saved_ = false;
};

INSTANTIATE_TEST_SUITE_P(Scan, GridKnnTest, ::testing::Values(true, false),
                         [](const ::testing::TestParamInfo<bool>& param) {
                           return param.param ? "Wide" : "Narrow";
                         });

// Every resolved query must return KdIndex::Knn's list over the same array bit for bit
// (indices, squared distances, order); returns how many of the queries were resolved.
int ExpectSameAsTree(const std::vector<Eigen::Vector3f>& points, float cell,
                     const std::vector<Eigen::Vector3f>& queries, int k, int max_ring) {
  KdIndex tree;
  EXPECT_TRUE(tree.Build(points).ok());
  GridKnn grid;
  grid.Build(points, cell);
  std::vector<Neighbor> expected, found;
  int resolved = 0;
  for (std::size_t q = 0; q < queries.size(); ++q) {
    if (!grid.Knn(queries[q], k, max_ring, &found)) continue;
    ++resolved;
    tree.Knn(queries[q], k, &expected);
    EXPECT_EQ(found.size(), expected.size()) << "query " << q << " k " << k;
    for (std::size_t j = 0; j < std::min(found.size(), expected.size()); ++j) {
      EXPECT_EQ(found[j].slot, expected[j].slot) << "query " << q << " k " << k << " j " << j;
      EXPECT_EQ(found[j].dist2, expected[j].dist2) << "query " << q << " k " << k << " j " << j;
    }
  }
  return resolved;
}

TEST_P(GridKnnTest, ResolvedQueriesEqualTheTree) {
  for (CloudKind kind : {CloudKind::kUniform, CloudKind::kClustered, CloudKind::kDuplicates}) {
    const std::vector<Eigen::Vector3f> points = MakeCloud(kind, 4000, 7);
    std::vector<Eigen::Vector3f> queries(points.begin(), points.begin() + 300);
    std::mt19937 rng(11);
    std::uniform_real_distribution<float> uni(-0.2f, 1.2f);
    for (int i = 0; i < 200; ++i) queries.emplace_back(uni(rng), uni(rng), uni(rng));
    for (int k : {1, 7, 17, 32}) {
      for (int ring : {0, 1, 2, 3}) {
        for (float cell : {0.02f, 0.05f, 0.15f}) {
          const int resolved = ExpectSameAsTree(points, cell, queries, k, ring);
          if (kind == CloudKind::kUniform && ring >= 1 && cell == 0.15f && k <= 17) {
            EXPECT_GT(resolved, 250) << "k " << k << " ring " << ring;
          }
        }
      }
    }
  }
}

// Points on a coarse lattice: many neighbours tie at the k-th distance, and the ties must be
// broken by index as the tree does.
TEST_P(GridKnnTest, TiesBreakByIndex) {
  std::vector<Eigen::Vector3f> points;
  for (int z = 0; z < 6; ++z) {
    for (int y = 0; y < 12; ++y) {
      for (int x = 0; x < 12; ++x) points.emplace_back(0.1f * x, 0.1f * y, 0.1f * z);
    }
  }
  // Reversed, so that index order and position order differ.
  std::vector<Eigen::Vector3f> reversed(points.rbegin(), points.rend());
  for (int k : {4, 7, 19}) {
    EXPECT_GT(ExpectSameAsTree(points, 0.1f, points, k, 3), 0);
    EXPECT_GT(ExpectSameAsTree(reversed, 0.13f, reversed, k, 3), 0);
  }
}

TEST_P(GridKnnTest, NonFinitePointsAndQueries) {
  std::vector<Eigen::Vector3f> points = MakeCloud(CloudKind::kUniform, 500, 3);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  points[10] = Eigen::Vector3f(nan, 0.5f, 0.5f);
  points[20] = Eigen::Vector3f(std::numeric_limits<float>::infinity(), 0.5f, 0.5f);
  GridKnn grid;
  grid.Build(points, 0.1f);
  EXPECT_EQ(grid.size(), 498u);
  std::vector<Neighbor> found;
  EXPECT_FALSE(grid.Knn(Eigen::Vector3f(nan, 0.0f, 0.0f), 5, 3, &found));
  // Far off the grid: not within three rings of the nearest cell.
  EXPECT_FALSE(grid.Knn(Eigen::Vector3f(5.0f, 5.0f, 5.0f), 5, 3, &found));
  EXPECT_FALSE(grid.Knn(Eigen::Vector3f(nan, 0.0f, 0.0f), 5, GridKnn::kAllRings, &found));
  EXPECT_GT(ExpectSameAsTree(points, 0.1f, points, 9, 2), 400);
  for (const Eigen::Vector3f& q : points) {
    if (!grid.Knn(q, 9, 2, &found)) continue;
    for (const Neighbor& n : found) EXPECT_TRUE(n.slot != 10 && n.slot != 20);
  }
}

// A bound on the k-th distance only prunes: a valid one gives the same answers, a too small
// one leaves the query unresolved, never a wrong list.
TEST_P(GridKnnTest, DistanceBoundNeverChangesAnAnswer) {
  const std::vector<Eigen::Vector3f> points = MakeCloud(CloudKind::kDuplicates, 3000, 5);
  KdIndex tree;
  ASSERT_TRUE(tree.Build(points).ok());
  GridKnn grid;
  grid.Build(points, 0.1f);
  std::vector<Neighbor> expected, found;
  int resolved_valid = 0, resolved_small = 0;
  for (std::size_t q = 0; q < 400; ++q) {
    tree.Knn(points[q], 17, &expected);
    const float kth = expected.back().dist2;
    for (float factor : {1.0f, 1.5f, 0.999f, 0.5f}) {
      if (!grid.Knn(points[q], 17, 2, &found, kth * factor)) continue;
      if (factor >= 1.0f) ++resolved_valid;
      if (factor < 1.0f) ++resolved_small;
      ASSERT_EQ(found.size(), expected.size());
      for (std::size_t j = 0; j < found.size(); ++j) {
        EXPECT_EQ(found[j].slot, expected[j].slot) << q << " " << factor;
        EXPECT_EQ(found[j].dist2, expected[j].dist2) << q << " " << factor;
      }
    }
  }
  EXPECT_GT(resolved_valid, 600);
  // Below the k-th distance fewer than k points pass (ties at it aside): hardly any resolve.
  EXPECT_LT(resolved_small, resolved_valid / 4);
}

// With every ring allowed each finite query resolves, off the grid and far from every point
// included, and the list is the tree's.
TEST_P(GridKnnTest, AllRingsResolveEveryQuery) {
  for (CloudKind kind : {CloudKind::kUniform, CloudKind::kClustered, CloudKind::kDuplicates}) {
    const std::vector<Eigen::Vector3f> points = MakeCloud(kind, 3000, 9);
    std::vector<Eigen::Vector3f> queries(points.begin(), points.begin() + 100);
    std::mt19937 rng(13);
    std::uniform_real_distribution<float> uni(-3.0f, 4.0f);
    for (int i = 0; i < 200; ++i) queries.emplace_back(uni(rng), uni(rng), uni(rng));
    queries.emplace_back(-40.0f, 0.5f, 0.5f);
    queries.emplace_back(0.5f, 0.5f, 25.0f);
    for (int k : {1, 17, 40}) {
      for (float cell : {0.03f, 0.2f}) {
        EXPECT_EQ(ExpectSameAsTree(points, cell, queries, k, GridKnn::kAllRings),
                  static_cast<int>(queries.size()))
            << "k " << k << " cell " << cell;
      }
    }
  }
}

// A bound below the k-th distance of a query whose rings reach every cell leaves it
// unresolved instead of returning a short list.
TEST_P(GridKnnTest, TooSmallBoundOverTheWholeGridIsUnresolved) {
  const std::vector<Eigen::Vector3f> points = MakeCloud(CloudKind::kUniform, 200, 4);
  GridKnn grid;
  grid.Build(points, 0.5f);
  std::vector<Neighbor> found;
  ASSERT_TRUE(grid.Knn(points[0], 20, GridKnn::kAllRings, &found));
  const float kth = found.back().dist2;
  EXPECT_FALSE(grid.Knn(points[0], 20, GridKnn::kAllRings, &found, 0.5f * kth));
  EXPECT_TRUE(grid.Knn(points[0], 20, GridKnn::kAllRings, &found, kth));
  EXPECT_EQ(found.size(), 20u);
}

TEST_P(GridKnnTest, FewerPointsThanK) {
  const std::vector<Eigen::Vector3f> points = MakeCloud(CloudKind::kUniform, 5, 2);
  // Every cell is scanned within the rings: the whole set, sorted.
  EXPECT_EQ(ExpectSameAsTree(points, 0.5f, points, 8, 3), 5);
}

// Lists longer than the stack's 64 keys and lists of every length around the small sizes a
// faster list may special-case (16, 17, 32, 64, 65): the same answers as the tree.
TEST_P(GridKnnTest, LongAndBoundaryListLengths) {
  const std::vector<Eigen::Vector3f> points = MakeCloud(CloudKind::kClustered, 3000, 21);
  const std::vector<Eigen::Vector3f> queries(points.begin(), points.begin() + 120);
  for (int k : {15, 16, 17, 18, 31, 32, 33, 63, 64, 65, 130, 400}) {
    EXPECT_EQ(ExpectSameAsTree(points, 0.1f, queries, k, GridKnn::kAllRings), 120) << "k " << k;
  }
}

// A dense lattice queried at its points with a bound from the tree's own k-th distance:
// dozens of candidates tie at each distance and pass the bound together, and the order
// among them must be the tree's (by index).
TEST_P(GridKnnTest, ManyTiesUnderABound) {
  std::vector<Eigen::Vector3f> points;
  for (int z = 0; z < 8; ++z) {
    for (int y = 0; y < 8; ++y) {
      for (int x = 0; x < 8; ++x) points.emplace_back(0.05f * x, 0.05f * y, 0.05f * z);
    }
  }
  std::vector<Eigen::Vector3f> shuffled = points;
  std::mt19937 rng(5);
  std::shuffle(shuffled.begin(), shuffled.end(), rng);
  KdIndex tree;
  ASSERT_TRUE(tree.Build(shuffled).ok());
  GridKnn grid;
  grid.Build(shuffled, 0.07f);
  std::vector<Neighbor> expected, found;
  for (int k : {7, 17, 27, 40, 70}) {
    int resolved = 0;
    for (std::size_t q = 0; q < shuffled.size(); q += 7) {
      tree.Knn(shuffled[q], k, &expected);
      for (float bound : {std::numeric_limits<float>::infinity(), expected.back().dist2,
                          1.2f * expected.back().dist2}) {
        if (!grid.Knn(shuffled[q], k, GridKnn::kAllRings, &found, bound)) continue;
        ++resolved;
        ASSERT_EQ(found.size(), expected.size());
        for (std::size_t j = 0; j < found.size(); ++j) {
          EXPECT_EQ(found[j].slot, expected[j].slot) << q << " k " << k << " j " << j;
          EXPECT_EQ(found[j].dist2, expected[j].dist2) << q << " k " << k << " j " << j;
        }
      }
    }
    EXPECT_GT(resolved, 0) << "k " << k;
  }
}

}  // namespace
}  // namespace scanclean
