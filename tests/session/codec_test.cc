#include <gtest/gtest.h>

#include "server/session/delta_codec.h"
#include "tests/session/session_test_util.h"

namespace scanclean {
namespace {

TEST(DeltaCodecTest, RoundTripsEveryColumn) {
  PointSet set = testing::FullLattice(3);
  ASSERT_TRUE(set.AddAttribute({"intensity", ScalarType::kUInt16}).ok());
  set.mutable_attribute(0)[4] = 17.0;
  Edit edit = testing::MoveEdit(set, {4, 5}, {1, 2, 3});
  edit.removed = {7};
  Edit add = testing::AddEdit(set, 2, {9, 9, 9});
  edit.added = add.added;
  edit.added.attributes = {{1.5, 2.5}};
  absl::StatusOr<Delta> delta = MakeDelta(set, edit);
  ASSERT_TRUE(delta.ok()) << delta.status();
  delta->version = 42;
  const std::string bytes = EncodeDelta(*delta);
  absl::StatusOr<Delta> back = DecodeDelta(bytes);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->version, 42u);
  EXPECT_EQ(back->removed.ids, delta->removed.ids);
  EXPECT_EQ(back->changed_before.positions, delta->changed_before.positions);
  EXPECT_EQ(back->changed_after.positions, delta->changed_after.positions);
  EXPECT_EQ(back->changed_before.attributes, delta->changed_before.attributes);
  EXPECT_EQ(back->added.ids, delta->added.ids);
  EXPECT_EQ(back->added.colors, delta->added.colors);
  EXPECT_EQ(back->added.attributes, delta->added.attributes);
  // Applying the decoded delta equals applying the original.
  PointSet a = set;
  PointSet b = set;
  ASSERT_TRUE(ApplyDelta(*delta, &a).ok());
  ASSERT_TRUE(ApplyDelta(*back, &b).ok());
  EXPECT_TRUE(SamePoints(a, b));
}

TEST(DeltaCodecTest, RejectsTruncatedAndGarbageInput) {
  PointSet set = testing::FullLattice(2);
  absl::StatusOr<Delta> delta = MakeDelta(set, testing::RemoveEdit({1, 2}));
  ASSERT_TRUE(delta.ok());
  const std::string bytes = EncodeDelta(*delta);
  for (std::size_t n : {std::size_t{0}, std::size_t{3}, bytes.size() / 2, bytes.size() - 1}) {
    EXPECT_EQ(DecodeDelta(bytes.substr(0, n)).status().code(), absl::StatusCode::kDataLoss) << n;
  }
  EXPECT_EQ(DecodeDelta(bytes + "x").status().code(), absl::StatusCode::kDataLoss);
  std::string huge = bytes;
  huge[20] = '\xff';  // the first batch's count
  huge[21] = '\xff';
  EXPECT_FALSE(DecodeDelta(huge).ok());
  EXPECT_NE(Checksum("a"), Checksum("b"));
}

}  // namespace
}  // namespace scanclean
