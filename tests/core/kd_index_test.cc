#include "server/core/kd_index.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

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

void ExpectQueriesMatch(const KdIndex& index, const PointSet& set, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> uni(-0.1f, 1.1f);
  std::vector<Neighbor> found;
  for (int q = 0; q < 100; ++q) {
    const Eigen::Vector3f query(uni(rng), uni(rng), uni(rng));
    for (int k : {1, 7, 32}) {
      index.Knn(query, k, &found);
      EXPECT_TRUE(SameDistances(Dists(found), BruteKnn(set, query, k))) << "k " << k;
      for (const Neighbor& n : found) {
        ASSERT_LT(n.slot, set.slot_count());
        ASSERT_TRUE(set.is_live(n.slot));
        EXPECT_NEAR(n.dist2, (set.positions()[n.slot] - query).squaredNorm(), 1e-6f);
      }
    }
    for (float radius : {0.0f, 0.03f, 0.2f}) {
      index.Radius(query, radius, &found);
      EXPECT_TRUE(SameDistances(Dists(found), BruteRadius(set, query, radius))) << radius;
    }
  }
}

class KdIndexCloudTest : public ::testing::TestWithParam<CloudKind> {};

TEST_P(KdIndexCloudTest, SpanBuildMatchesBruteForce) {
  const std::vector<Eigen::Vector3f> points = MakeCloud(GetParam(), 4000, 21);
  KdIndex index;
  ASSERT_TRUE(index.Build(std::span<const Eigen::Vector3f>(points)).ok());
  EXPECT_EQ(index.size(), points.size());
  EXPECT_TRUE(index.SlotsInTreeOrder().empty());
  // Span indices equal slots of a set built in the same order.
  ExpectQueriesMatch(index, MakeSet(points), 1);
}

TEST_P(KdIndexCloudTest, PointSetBuildSkipsTombstones) {
  PointSet set = MakeSet(MakeCloud(GetParam(), 4000, 22));
  for (PointId id = 0; id < 4000; id += 3) set.Erase(id);
  KdIndex index;
  ASSERT_TRUE(index.Build(set).ok());
  EXPECT_EQ(index.size(), set.size());
  std::vector<Slot> tree_slots(index.SlotsInTreeOrder().begin(), index.SlotsInTreeOrder().end());
  std::sort(tree_slots.begin(), tree_slots.end());
  std::vector<Slot> live;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) live.push_back(s);
  }
  EXPECT_EQ(tree_slots, live);
  ExpectQueriesMatch(index, set, 2);
}

INSTANTIATE_TEST_SUITE_P(Clouds, KdIndexCloudTest,
                         ::testing::Values(CloudKind::kUniform, CloudKind::kClustered,
                                           CloudKind::kDuplicates));

TEST(KdIndexTest, EmptyOnePointAndKAboveSize) {
  KdIndex index;
  std::vector<Neighbor> found{{3, 1.0f}};
  index.Knn(Eigen::Vector3f::Zero(), 4, &found);
  EXPECT_TRUE(found.empty());
  ASSERT_TRUE(index.Build(std::span<const Eigen::Vector3f>()).ok());
  EXPECT_TRUE(index.empty());
  index.Radius(Eigen::Vector3f::Zero(), 10.0f, &found);
  EXPECT_TRUE(found.empty());

  const std::vector<Eigen::Vector3f> one{{1, 1, 1}};
  ASSERT_TRUE(index.Build(std::span<const Eigen::Vector3f>(one)).ok());
  index.Knn(Eigen::Vector3f::Zero(), 4, &found);
  ASSERT_EQ(found.size(), 1u);
  EXPECT_EQ(found[0].slot, 0u);
  EXPECT_FLOAT_EQ(found[0].dist2, 3.0f);
  index.Knn(Eigen::Vector3f::Zero(), 0, &found);
  EXPECT_TRUE(found.empty());

  const std::vector<Eigen::Vector3f> five = MakeCloud(CloudKind::kUniform, 5, 4);
  ASSERT_TRUE(index.Build(std::span<const Eigen::Vector3f>(five)).ok());
  index.Knn(Eigen::Vector3f::Zero(), 50, &found);
  EXPECT_EQ(found.size(), 5u);
  EXPECT_TRUE(SameDistances(Dists(found), BruteKnn(MakeSet(five), Eigen::Vector3f::Zero(), 50)));
}

TEST(KdIndexTest, RadiusIsInclusive) {
  const std::vector<Eigen::Vector3f> pts{{0, 0, 0}, {0.5f, 0, 0}, {1, 0, 0}};
  KdIndex index;
  ASSERT_TRUE(index.Build(std::span<const Eigen::Vector3f>(pts)).ok());
  std::vector<Neighbor> found;
  index.Radius(Eigen::Vector3f::Zero(), 0.5f, &found);
  ASSERT_EQ(found.size(), 2u);
  EXPECT_EQ(found[0].slot, 0u);
  EXPECT_EQ(found[1].slot, 1u);
  index.Radius(Eigen::Vector3f::Zero(), -1.0f, &found);
  EXPECT_TRUE(found.empty());
}

TEST(KdIndexTest, DuplicatesComeOutBySlot) {
  const std::vector<Eigen::Vector3f> pts(20, Eigen::Vector3f(0.3f, 0.3f, 0.3f));
  KdIndex index;
  ASSERT_TRUE(index.Build(std::span<const Eigen::Vector3f>(pts)).ok());
  std::vector<Neighbor> found;
  index.Knn(Eigen::Vector3f(0.3f, 0.3f, 0.3f), 20, &found);
  ASSERT_EQ(found.size(), 20u);
  for (int i = 0; i < 20; ++i) {
    EXPECT_EQ(found[i].slot, static_cast<Slot>(i));
    EXPECT_EQ(found[i].dist2, 0.0f);
  }
}

TEST(KdIndexTest, BuildWithIdsReportsTheIds) {
  // Four points tied around the origin, given with descending ids: the two kept are the
  // lowest ids, reported as ids; a NaN point is skipped with its id; mismatched spans fail.
  const std::vector<Eigen::Vector3f> pts{{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {NAN, 0, 0}, {0, -1, 0}};
  const std::vector<Slot> ids{40, 30, 20, 15, 10};
  KdIndex index;
  ASSERT_TRUE(index.Build(std::span<const Eigen::Vector3f>(pts), std::span<const Slot>(ids)).ok());
  EXPECT_EQ(index.size(), 4u);
  std::vector<Neighbor> found;
  index.Knn(Eigen::Vector3f::Zero(), 2, &found);
  ASSERT_EQ(found.size(), 2u);
  EXPECT_EQ(found[0].slot, 10u);
  EXPECT_EQ(found[1].slot, 20u);
  const std::vector<Slot> short_ids{1, 2};
  EXPECT_FALSE(
      index.Build(std::span<const Eigen::Vector3f>(pts), std::span<const Slot>(short_ids)).ok());
}

TEST(KdIndexTest, TiesAtTheKthDistanceKeepTheLowestSlots) {
  // A regular grid: every query has many neighbours tied at its k-th distance. Whatever the
  // tree's shape (whole set, subsets, shuffled input order), the k nearest are the lowest
  // slots among the tied ones.
  PointSet set;
  for (int i = 0; i < 24; ++i) {
    for (int j = 0; j < 24; ++j) set.Add(Eigen::Vector3f(0.25f * i, 0.25f * j, 0.0f));
  }
  const auto positions = set.positions();
  std::vector<Slot> every(set.slot_count());
  for (Slot s = 0; s < set.slot_count(); ++s) every[s] = s;
  std::vector<Slot> half;  // a subset holding a band around the queries
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (std::abs(positions[s].x() - 3.0f) <= 1.6f) half.push_back(s);
  }
  std::vector<Slot> shuffled = every;
  std::shuffle(shuffled.begin(), shuffled.end(), std::mt19937(7));
  KdIndex whole, subset, unordered;
  ASSERT_TRUE(whole.Build(set).ok());
  ASSERT_TRUE(subset.Build(set, half).ok());
  ASSERT_TRUE(unordered.Build(set, shuffled).ok());
  for (int k : {4, 5, 9, 12, 13, 21}) {
    for (Slot q : {Slot{12 * 24 + 12}, Slot{13 * 24 + 11}, Slot{11 * 24 + 10}}) {
      std::vector<Neighbor> a, b, c;
      whole.Knn(positions[q], k, &a);
      subset.Knn(positions[q], k, &b);
      unordered.Knn(positions[q], k, &c);
      // The brute-force answer ranked by (distance, slot).
      std::vector<Neighbor> brute;
      for (Slot s : every) {
        brute.push_back(Neighbor{s, (positions[s] - positions[q]).squaredNorm()});
      }
      std::sort(brute.begin(), brute.end(), [](const Neighbor& x, const Neighbor& y) {
        return x.dist2 < y.dist2 || (x.dist2 == y.dist2 && x.slot < y.slot);
      });
      brute.resize(static_cast<std::size_t>(k));
      ASSERT_EQ(a.size(), brute.size());
      ASSERT_EQ(b.size(), brute.size());
      ASSERT_EQ(c.size(), brute.size());
      for (std::size_t i = 0; i < brute.size(); ++i) {
        EXPECT_EQ(a[i].slot, brute[i].slot) << "k " << k << " query " << q << " rank " << i;
        EXPECT_EQ(b[i].slot, brute[i].slot) << "k " << k << " query " << q << " rank " << i;
        EXPECT_EQ(c[i].slot, brute[i].slot) << "k " << k << " query " << q << " rank " << i;
      }
    }
  }
}

TEST(KdIndexTest, NonFinitePointsAreLeftOut) {
  const std::vector<Eigen::Vector3f> pts{{0, 0, 0}, {NAN, 0, 0}, {1, 0, 0}, {0, INFINITY, 0}};
  KdIndex index;
  ASSERT_TRUE(index.Build(std::span<const Eigen::Vector3f>(pts)).ok());
  EXPECT_EQ(index.size(), 2u);
  std::vector<Neighbor> found;
  index.Knn(Eigen::Vector3f(0.9f, 0, 0), 4, &found);
  ASSERT_EQ(found.size(), 2u);
  EXPECT_EQ(found[0].slot, 2u);  // indices into the original span
  EXPECT_EQ(found[1].slot, 0u);
  index.Knn(Eigen::Vector3f(NAN, 0, 0), 4, &found);
  EXPECT_TRUE(found.empty());

  PointSet set = MakeSet(pts);
  ASSERT_TRUE(index.Build(set).ok());
  EXPECT_EQ(index.size(), 2u);
  const std::vector<Slot> subset{0, 1};
  ASSERT_TRUE(index.Build(set, subset).ok());
  EXPECT_EQ(index.size(), 1u);
  EXPECT_GT(index.MemoryBytes(), 0u);
}

}  // namespace
}  // namespace scanclean
