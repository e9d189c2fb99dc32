#include "server/core/selection.h"

#include <gtest/gtest.h>

namespace scanclean {
namespace {

TEST(SelectionTest, SortsDeduplicatesAndCombines) {
  Selection s({5, 1, 3, 3, 9});
  EXPECT_EQ(std::vector<PointId>(s.ids().begin(), s.ids().end()),
            (std::vector<PointId>{1, 3, 5, 9}));
  s.Add(std::vector<PointId>{2, 9, 2});
  EXPECT_EQ(s.size(), 5u);
  EXPECT_TRUE(s.Contains(2));
  s.Subtract(std::vector<PointId>{1, 5, 77});
  EXPECT_EQ(std::vector<PointId>(s.ids().begin(), s.ids().end()), (std::vector<PointId>{2, 3, 9}));
  s.Clear();
  EXPECT_TRUE(s.empty());
}

TEST(SelectionTest, InvertAndPruneFollowTheLivePoints) {
  PointSet set;
  for (int i = 0; i < 6; ++i) set.Add(Eigen::Vector3f(i, 0, 0));
  set.Erase(4);
  Selection s({0, 2});
  s.Invert(set);
  EXPECT_EQ(std::vector<PointId>(s.ids().begin(), s.ids().end()), (std::vector<PointId>{1, 3, 5}));
  s.Invert(set);
  EXPECT_EQ(std::vector<PointId>(s.ids().begin(), s.ids().end()), (std::vector<PointId>{0, 2}));
  Selection stale({0, 4, 5});
  stale.Prune(set);
  EXPECT_EQ(std::vector<PointId>(stale.ids().begin(), stale.ids().end()),
            (std::vector<PointId>{0, 5}));
  Selection all;
  all.Invert(set);
  EXPECT_EQ(all.size(), set.size());
}

}  // namespace
}  // namespace scanclean
