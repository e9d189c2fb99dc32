#include "server/core/knn_graph.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <vector>

#include "tests/core/spatial_test_clouds.h"

namespace scanclean {
namespace {

using testing::BruteKnn;
using testing::CloudKind;
using testing::MakeCloud;
using testing::MakeSet;
using testing::SameDistances;

std::vector<Slot> LiveSlots(const PointSet& set) {
  std::vector<Slot> out;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) out.push_back(s);
  }
  return out;
}

void ExpectGraphMatchesBruteForce(const PointSet& set, std::span<const Slot> queries,
                                  const KnnGraph& graph, int k, int skip) {
  ASSERT_EQ(graph.size(), queries.size());
  EXPECT_EQ(graph.k(), k);
  EXPECT_EQ(graph.skip(), skip);
  for (std::size_t row = 0; row < graph.size(); ++row) {
    const Slot self = queries[row];
    ASSERT_EQ(graph.query_slot(row), self);
    const Eigen::Vector3f& p = set.positions()[self];
    const std::vector<float> expected = BruteKnn(set, p, k, INFINITY, self, skip);
    const std::span<const float> d2 = graph.Dist2(row);
    const std::span<const Slot> nb = graph.Neighbors(row);
    ASSERT_EQ(static_cast<std::size_t>(graph.Count(row)), nb.size());
    ASSERT_EQ(d2.size(), nb.size());
    EXPECT_TRUE(SameDistances(std::vector<float>(d2.begin(), d2.end()), expected)) << "row " << row;
    for (std::size_t j = 0; j < nb.size(); ++j) {
      EXPECT_NE(nb[j], self);
      ASSERT_TRUE(set.is_live(nb[j]));
      EXPECT_NEAR(d2[j], (set.positions()[nb[j]] - p).squaredNorm(), 1e-6f);
      if (j > 0) {
        EXPECT_TRUE(d2[j - 1] < d2[j] || (d2[j - 1] == d2[j] && nb[j - 1] < nb[j]));
      }
    }
  }
}

struct GraphCase {
  CloudKind kind;
  int k;
  int skip;
};

class KnnGraphCloudTest : public ::testing::TestWithParam<GraphCase> {};

TEST_P(KnnGraphCloudTest, MatchesBruteForce) {
  const GraphCase c = GetParam();
  PointSet set = MakeSet(MakeCloud(c.kind, 2500, 31));
  for (PointId id = 1; id < 2500; id += 7) set.Erase(id);  // tombstones are not neighbours
  const std::vector<Slot> queries = LiveSlots(set);
  KnnGraphOptions options;
  options.k = c.k;
  options.skip = c.skip;
  options.threads = 2;
  absl::StatusOr<KnnGraph> graph = BuildKnnGraph(set, queries, options);
  ASSERT_TRUE(graph.ok()) << graph.status();
  ExpectGraphMatchesBruteForce(set, queries, *graph, c.k, c.skip);
}

INSTANTIATE_TEST_SUITE_P(Clouds, KnnGraphCloudTest,
                         ::testing::Values(GraphCase{CloudKind::kUniform, 16, 0},
                                           GraphCase{CloudKind::kUniform, 8, 3},
                                           GraphCase{CloudKind::kClustered, 12, 5},
                                           GraphCase{CloudKind::kDuplicates, 10, 0},
                                           GraphCase{CloudKind::kDuplicates, 6, 2}));

TEST(KnnGraphTest, SubsetOfQueriesInAnyOrder) {
  const PointSet set = MakeSet(MakeCloud(CloudKind::kUniform, 3000, 8));
  std::vector<Slot> queries;
  for (int s = 2999; s > 0; s -= 13) queries.push_back(static_cast<Slot>(s));
  queries.push_back(queries.front());  // a repeated query gets the same row twice
  KnnGraphOptions options;
  options.k = 9;
  absl::StatusOr<KnnGraph> graph = BuildKnnGraph(set, queries, options);
  ASSERT_TRUE(graph.ok());
  ExpectGraphMatchesBruteForce(set, queries, *graph, 9, 0);
  const std::size_t last = queries.size() - 1;
  EXPECT_TRUE(std::equal(graph->Neighbors(0).begin(), graph->Neighbors(0).end(),
                         graph->Neighbors(last).begin(), graph->Neighbors(last).end()));
}

TEST(KnnGraphTest, OneAndManyThreadsAgreeExactly) {
  const PointSet set = MakeSet(MakeCloud(CloudKind::kDuplicates, 20000, 9));
  const std::vector<Slot> queries = LiveSlots(set);
  KnnGraphOptions options;
  options.k = 16;
  options.skip = 1;
  options.threads = 1;
  absl::StatusOr<KnnGraph> one = BuildKnnGraph(set, queries, options);
  ASSERT_TRUE(one.ok());
  for (int threads : {0, 2, 4}) {
    options.threads = threads;
    absl::StatusOr<KnnGraph> many = BuildKnnGraph(set, queries, options);
    ASSERT_TRUE(many.ok());
    ASSERT_EQ(many->size(), one->size());
    for (std::size_t row = 0; row < one->size(); ++row) {
      const auto a = one->Neighbors(row), b = many->Neighbors(row);
      ASSERT_TRUE(std::equal(a.begin(), a.end(), b.begin(), b.end())) << "row " << row;
      const auto da = one->Dist2(row), db = many->Dist2(row);
      ASSERT_TRUE(std::equal(da.begin(), da.end(), db.begin(), db.end()));
    }
  }
}

TEST(KnnGraphTest, DuplicatesOfThePointAreNeighboursButNotItself) {
  PointSet set;
  for (int i = 0; i < 4; ++i) set.Add(Eigen::Vector3f(0.5f, 0.5f, 0.5f));
  set.Add(Eigen::Vector3f(0.6f, 0.5f, 0.5f));
  const std::vector<Slot> queries{0, 2};
  KnnGraphOptions options;
  options.k = 4;
  absl::StatusOr<KnnGraph> graph = BuildKnnGraph(set, queries, options);
  ASSERT_TRUE(graph.ok());
  EXPECT_EQ(std::vector<Slot>(graph->Neighbors(0).begin(), graph->Neighbors(0).end()),
            (std::vector<Slot>{1, 2, 3, 4}));
  EXPECT_EQ(std::vector<Slot>(graph->Neighbors(1).begin(), graph->Neighbors(1).end()),
            (std::vector<Slot>{0, 1, 3, 4}));
  EXPECT_EQ(graph->Dist2(1)[2], 0.0f);
  EXPECT_NEAR(graph->Dist2(1)[3], 0.01f, 1e-6f);
}

TEST(KnnGraphTest, ManyDuplicatesStillExcludeOneCopy) {
  PointSet set;
  for (int i = 0; i < 30; ++i) set.Add(Eigen::Vector3f(0.1f, 0.2f, 0.3f));
  const std::vector<Slot> queries = LiveSlots(set);
  KnnGraphOptions options;
  options.k = 5;
  options.skip = 2;
  absl::StatusOr<KnnGraph> graph = BuildKnnGraph(set, queries, options);
  ASSERT_TRUE(graph.ok());
  for (std::size_t row = 0; row < graph->size(); ++row) {
    ASSERT_EQ(graph->Count(row), 5);
    for (Slot s : graph->Neighbors(row)) EXPECT_NE(s, queries[row]);
    for (float d2 : graph->Dist2(row)) EXPECT_EQ(d2, 0.0f);
  }
}

TEST(KnnGraphTest, TinySetsGiveShorterRows) {
  PointSet set;
  KnnGraphOptions options;
  options.k = 4;
  options.skip = 1;
  absl::StatusOr<KnnGraph> graph = BuildKnnGraph(set, {}, options);
  ASSERT_TRUE(graph.ok());
  EXPECT_EQ(graph->size(), 0u);

  set.Add(Eigen::Vector3f(0, 0, 0));
  std::vector<Slot> queries{0};
  graph = BuildKnnGraph(set, queries, options);
  ASSERT_TRUE(graph.ok());
  EXPECT_EQ(graph->Count(0), 0);
  EXPECT_TRUE(graph->Neighbors(0).empty());

  for (int i = 1; i < 4; ++i) set.Add(Eigen::Vector3f(i, 0, 0));  // k + skip >= n
  queries = LiveSlots(set);
  graph = BuildKnnGraph(set, queries, options);
  ASSERT_TRUE(graph.ok());
  for (std::size_t row = 0; row < 4; ++row) EXPECT_EQ(graph->Count(row), 2);
  ExpectGraphMatchesBruteForce(set, queries, *graph, 4, 1);
}

TEST(KnnGraphTest, NonFinitePositionsAreNeitherQueriedNorNeighbours) {
  PointSet set;
  set.Add(Eigen::Vector3f(0, 0, 0));
  set.Add(Eigen::Vector3f(NAN, 0, 0));
  set.Add(Eigen::Vector3f(1, 0, 0));
  const std::vector<Slot> queries{0, 1, 2};
  KnnGraphOptions options;
  options.k = 3;
  absl::StatusOr<KnnGraph> graph = BuildKnnGraph(set, queries, options);
  ASSERT_TRUE(graph.ok());
  EXPECT_EQ(graph->Count(0), 1);
  EXPECT_EQ(graph->Neighbors(0)[0], 2u);
  EXPECT_EQ(graph->Count(1), 0);
  EXPECT_EQ(graph->Count(2), 1);
}

TEST(KnnGraphTest, InvalidInputs) {
  PointSet set = MakeSet(MakeCloud(CloudKind::kUniform, 10, 1));
  const std::vector<Slot> queries{0, 1};
  for (KnnGraphOptions bad : {KnnGraphOptions{0, 0, 0}, KnnGraphOptions{2000, 0, 0},
                              KnnGraphOptions{4, -1, 0}, KnnGraphOptions{4, 0, -3}}) {
    EXPECT_EQ(Validate(bad).code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(BuildKnnGraph(set, queries, bad).status().code(), absl::StatusCode::kInvalidArgument);
  }
  EXPECT_TRUE(Validate(KnnGraphOptions{}).ok());
  const std::vector<Slot> out_of_range{0, 10};
  EXPECT_EQ(BuildKnnGraph(set, out_of_range, {}).status().code(),
            absl::StatusCode::kInvalidArgument);
  set.Erase(set.id(1));
  EXPECT_EQ(BuildKnnGraph(set, queries, {}).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(KnnGraphTest, CancellationReturnsCancelled) {
  const PointSet set = MakeSet(MakeCloud(CloudKind::kUniform, 5000, 2));
  const std::vector<Slot> queries = LiveSlots(set);
  Interrupter interrupter;
  interrupter.Cancel();
  EXPECT_EQ(BuildKnnGraph(set, queries, {}, &interrupter).status().code(),
            absl::StatusCode::kCancelled);
  // Cancelling from the progress sink, mid-way.
  Interrupter* self = nullptr;
  Interrupter midway([&](std::string_view, double fraction) {
    if (fraction > 0.2 && self != nullptr) self->Cancel();
  });
  self = &midway;
  KnnGraphOptions options;
  options.threads = 1;
  EXPECT_EQ(BuildKnnGraph(set, queries, options, &midway).status().code(),
            absl::StatusCode::kCancelled);
}

}  // namespace
}  // namespace scanclean
