#include "server/core/point_set.h"

#include <gtest/gtest.h>

#include <random>
#include <vector>

namespace scanclean {
namespace {

TEST(PointSetTest, AddAssignsSequentialIdsAndSlots) {
  PointSet set;
  for (int i = 0; i < 5; ++i) {
    EXPECT_EQ(set.Add(Eigen::Vector3f(i, 0, 0)), static_cast<Slot>(i));
  }
  EXPECT_EQ(set.size(), 5u);
  EXPECT_EQ(set.next_id(), 5u);
  for (PointId id = 0; id < 5; ++id) EXPECT_EQ(set.SlotOf(id), id);
  EXPECT_EQ(set.SlotOf(5), kNoSlot);
  EXPECT_EQ(set.SlotOf(kInvalidPointId), kNoSlot);
}

TEST(PointSetTest, EraseTombstonesAndIdsAreNeverReused) {
  PointSet set;
  for (int i = 0; i < 4; ++i) set.Add(Eigen::Vector3f(i, 0, 0));
  EXPECT_TRUE(set.Erase(1));
  EXPECT_FALSE(set.Erase(1));
  EXPECT_FALSE(set.Contains(1));
  EXPECT_EQ(set.size(), 3u);
  EXPECT_EQ(set.slot_count(), 4u);
  EXPECT_FALSE(set.is_live(1));
  const Slot s = set.Add(Eigen::Vector3f(9, 9, 9));
  EXPECT_EQ(set.id(s), 4u);  // fresh id, not 1
  EXPECT_DOUBLE_EQ(set.tombstone_ratio(), 1.0 / 5.0);
}

TEST(PointSetTest, RestoreBringsBackAnErasedIdAndRefusesLiveOnes) {
  PointSet set;
  for (int i = 0; i < 3; ++i) set.Add(Eigen::Vector3f(i, 0, 0));
  ASSERT_TRUE(set.Erase(0));
  EXPECT_EQ(set.Restore(1, Eigen::Vector3f::Zero()), kNoSlot);  // live
  EXPECT_EQ(set.Restore(kInvalidPointId, Eigen::Vector3f::Zero()), kNoSlot);
  const Slot s = set.Restore(0, Eigen::Vector3f(7, 7, 7));
  ASSERT_NE(s, kNoSlot);
  EXPECT_EQ(set.SlotOf(0), s);
  EXPECT_EQ(set.positions()[s], Eigen::Vector3f(7, 7, 7));
  // Restoring above next_id advances it so fresh ids stay unique.
  ASSERT_NE(set.Restore(10, Eigen::Vector3f::Zero()), kNoSlot);
  EXPECT_EQ(set.next_id(), 11u);
}

TEST(PointSetTest, RestoreRefillsTheTombstoneUntilCompaction) {
  PointSet set;
  set.EnableColors();
  for (int i = 0; i < 6; ++i) set.Add(Eigen::Vector3f(i, 0, 0));
  ASSERT_TRUE(set.Erase(2));
  EXPECT_EQ(set.SlotOf(2), kNoSlot);
  EXPECT_EQ(set.Restore(2, Eigen::Vector3f(2, 0, 0)), 2u);  // back into its own slot
  EXPECT_EQ(set.slot_count(), 6u);
  EXPECT_DOUBLE_EQ(set.tombstone_ratio(), 0.0);
  EXPECT_EQ(set.colors()[2], Rgba{});  // columns reset to defaults for the caller to fill

  ASSERT_TRUE(set.Erase(1));
  ASSERT_TRUE(set.Erase(4));
  set.Compact();  // slot numbers change: old slots of erased ids are forgotten
  EXPECT_EQ(set.slot_count(), 4u);
  const Slot s = set.Restore(4, Eigen::Vector3f(4, 0, 0));
  EXPECT_EQ(s, 4u);  // appended
  EXPECT_EQ(set.SlotOf(4), 4u);
  EXPECT_EQ(set.id(3), 5u);
  EXPECT_EQ(set.SlotOf(1), kNoSlot);
}

TEST(PointSetTest, CompactKeepsIdsOrderAndEveryColumn) {
  PointSet set(Eigen::Vector3d(1000.0, 2000.0, 0.0));
  set.EnableNormals();
  set.EnableColors();
  set.EnableRadii();
  int intensity = -1;
  ASSERT_TRUE(set.AddAttribute({"intensity", ScalarType::kUInt16}, &intensity).ok());
  for (int i = 0; i < 100; ++i) {
    const Slot s = set.Add(Eigen::Vector3f(i, 2 * i, 3 * i));
    set.mutable_normals()[s] = Eigen::Vector3f(0, 0, 1);
    set.mutable_colors()[s] = Rgba{static_cast<std::uint8_t>(i), 0, 0, 255};
    set.mutable_radii()[s] = 0.5f * i;
    set.mutable_attribute(intensity)[s] = 10.0 * i;
  }
  const PointSet before = set;
  for (PointId id = 0; id < 100; id += 3) ASSERT_TRUE(set.Erase(id));
  std::vector<Slot> old_of_new;
  set.Compact(&old_of_new);
  EXPECT_EQ(set.slot_count(), set.size());
  EXPECT_EQ(old_of_new.size(), set.size());
  EXPECT_DOUBLE_EQ(set.tombstone_ratio(), 0.0);
  PointId last = 0;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    const PointId id = set.id(s);
    EXPECT_NE(id % 3, 0u);
    if (s > 0) {
      EXPECT_GT(id, last);  // order preserved
    }
    last = id;
    const Slot b = before.SlotOf(id);
    EXPECT_EQ(old_of_new[s], b);
    EXPECT_EQ(set.positions()[s], before.positions()[b]);
    EXPECT_EQ(set.colors()[s], before.colors()[b]);
    EXPECT_EQ(set.radii()[s], before.radii()[b]);
    EXPECT_EQ(set.attribute(intensity)[s], before.attribute(intensity)[b]);
  }
}

TEST(PointSetTest, AttributesAreTypedAndUnique) {
  PointSet set;
  set.Add(Eigen::Vector3f::Zero());
  int a = -1;
  ASSERT_TRUE(set.AddAttribute({"classification", ScalarType::kUInt8}, &a).ok());
  EXPECT_EQ(a, 0);
  EXPECT_EQ(set.attribute(a).size(), 1u);
  int again = -1;
  EXPECT_TRUE(set.AddAttribute({"classification", ScalarType::kUInt8}, &again).ok());
  EXPECT_EQ(again, a);
  EXPECT_EQ(set.AddAttribute({"classification", ScalarType::kFloat32}).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(set.AddAttribute({"", ScalarType::kFloat32}).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(set.FindAttribute("classification"), 0);
  EXPECT_EQ(set.FindAttribute("nope"), -1);
}

TEST(PointSetTest, OriginKeepsLargeCoordinatesPrecise) {
  // UTM-like coordinates: float32 alone would step by 0.5 m at 5.4e6.
  const Eigen::Vector3d world(512345.125, 5432109.375, 301.25);
  PointSet set(Eigen::Vector3d(512000.0, 5432000.0, 300.0));
  const Slot s = set.Add(set.ToLocal(world));
  EXPECT_EQ(set.ToWorld(set.positions()[s]), world);
}

TEST(PointSetTest, LocalBoundsSkipTombstones) {
  PointSet set;
  set.Add(Eigen::Vector3f(0, 0, 0));
  set.Add(Eigen::Vector3f(100, 100, 100));
  set.Add(Eigen::Vector3f(1, 2, 3));
  set.Erase(1);
  const Eigen::AlignedBox3f box = set.LocalBounds();
  EXPECT_EQ(box.min(), Eigen::Vector3f(0, 0, 0));
  EXPECT_EQ(box.max(), Eigen::Vector3f(1, 2, 3));
  EXPECT_TRUE(PointSet().LocalBounds().isEmpty());
}

TEST(PointSetTest, SamePointsIgnoresSlotOrderButNotValues) {
  PointSet a;
  a.EnableColors();
  for (int i = 0; i < 10; ++i) a.Add(Eigen::Vector3f(i, i, i));
  PointSet b = a;
  b.Erase(3);
  b.Restore(3, Eigen::Vector3f(3, 3, 3));  // same content, different slot
  EXPECT_TRUE(SamePoints(a, b));
  b.mutable_colors()[b.SlotOf(3)] = Rgba{0, 0, 0, 255};
  EXPECT_FALSE(SamePoints(a, b));
  PointSet c = a;
  c.Erase(0);
  EXPECT_FALSE(SamePoints(a, c));
}

TEST(PointSetTest, ColumnsCanBeAddedAndDropped) {
  PointSet set;
  set.Add(Eigen::Vector3f::Zero());
  EXPECT_FALSE(set.has_normals());
  set.EnableNormals();
  ASSERT_TRUE(set.has_normals());
  EXPECT_EQ(set.normals().size(), 1u);
  set.Add(Eigen::Vector3f::Ones());
  EXPECT_EQ(set.normals().size(), 2u);
  set.DisableNormals();
  EXPECT_FALSE(set.has_normals());
  EXPECT_TRUE(set.normals().empty());
}

// 50 points with every column and an attribute; the values derive from the id.
PointSet FullSet() {
  PointSet set(Eigen::Vector3d(1000.0, 2000.0, 0.0));
  set.EnableNormals();
  set.EnableColors();
  set.EnableRadii();
  int intensity = -1;
  EXPECT_TRUE(set.AddAttribute({"intensity", ScalarType::kUInt16}, &intensity).ok());
  set.metadata()["las.scale"] = "0.001";
  for (int i = 0; i < 50; ++i) {
    const Slot s = set.Add(Eigen::Vector3f(i, 2 * i, 3 * i));
    set.mutable_normals()[s] = Eigen::Vector3f(0, 1, 0) * static_cast<float>(i);
    set.mutable_colors()[s] = Rgba{static_cast<std::uint8_t>(i), 0, 0, 255};
    set.mutable_radii()[s] = 0.5f * i;
    set.mutable_attribute(intensity)[s] = 10.0 * i;
  }
  return set;
}

// Every column of slot `s` in `a` equals that of the same id in `b`.
void ExpectSamePointAt(const PointSet& a, Slot s, const PointSet& b) {
  const Slot t = b.SlotOf(a.id(s));
  ASSERT_NE(t, kNoSlot);
  EXPECT_EQ(a.positions()[s], b.positions()[t]);
  EXPECT_EQ(a.normals()[s], b.normals()[t]);
  EXPECT_EQ(a.colors()[s], b.colors()[t]);
  EXPECT_EQ(a.radii()[s], b.radii()[t]);
  EXPECT_EQ(a.attribute(0)[s], b.attribute(0)[t]);
}

TEST(PointSetTest, PermuteMovesEveryColumnWithItsIdAndDropsTombstones) {
  PointSet set = FullSet();
  for (PointId id = 0; id < 50; id += 4) ASSERT_TRUE(set.Erase(id));
  const PointSet before = set;
  // The live slots, reversed.
  std::vector<Slot> order;
  for (Slot s = set.slot_count(); s-- > 0;) {
    if (set.is_live(s)) order.push_back(s);
  }
  ASSERT_TRUE(set.Permute(order).ok());
  EXPECT_EQ(set.slot_count(), set.size());
  EXPECT_EQ(set.size(), before.size());
  EXPECT_EQ(set.next_id(), before.next_id());
  EXPECT_EQ(set.metadata(), before.metadata());
  EXPECT_TRUE(SamePoints(set, before));
  for (Slot s = 0; s < set.slot_count(); ++s) {
    EXPECT_EQ(set.id(s), before.id(order[s]));  // ids are not renumbered
    EXPECT_EQ(set.SlotOf(set.id(s)), s);
    ExpectSamePointAt(set, s, before);
  }
  for (PointId id = 0; id < 50; id += 4) EXPECT_EQ(set.SlotOf(id), kNoSlot);
  // Erased ids come back (appended: their tombstones are gone) under the same id.
  const Slot back = set.Restore(8, Eigen::Vector3f(8, 16, 24));
  EXPECT_EQ(back, set.slot_count() - 1);
  EXPECT_EQ(set.SlotOf(8), back);
  const Slot fresh = set.Add(Eigen::Vector3f::Zero());
  EXPECT_EQ(fresh, set.slot_count() - 1);
  EXPECT_EQ(set.id(fresh), 50u);  // fresh ids continue after the old ones
}

TEST(PointSetTest, PermuteRefusesOrdersThatAreNotAPermutationOfTheLiveSlots) {
  PointSet set = FullSet();
  ASSERT_TRUE(set.Erase(3));
  const PointSet before = set;
  std::vector<Slot> live;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) live.push_back(s);
  }
  std::vector<Slot> missing(live.begin() + 1, live.end());
  std::vector<Slot> repeated = live;
  repeated[0] = repeated[1];
  std::vector<Slot> tombstone = live;
  tombstone[0] = 3;
  std::vector<Slot> out_of_range = live;
  out_of_range[0] = 1000;
  for (const auto& order : {missing, repeated, tombstone, out_of_range}) {
    EXPECT_EQ(set.Permute(order).code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(set.slot_count(), before.slot_count());
    for (Slot s = 0; s < set.slot_count(); ++s) EXPECT_EQ(set.id(s), before.id(s));
  }
  PointSet empty;
  EXPECT_TRUE(empty.Permute({}).ok());
  EXPECT_TRUE(empty.empty());
}

TEST(PointSetTest, InIdOrderUndoesAPermutation) {
  PointSet set = FullSet();
  std::vector<Slot> order(set.slot_count());
  for (Slot s = 0; s < order.size(); ++s) order[s] = (s * 17) % 50;  // 17 is prime to 50
  ASSERT_TRUE(set.Permute(order).ok());
  ASSERT_NE(set.id(1), 1u);
  ASSERT_TRUE(set.Erase(20));
  set.Restore(20, Eigen::Vector3f(20, 40, 60));  // back into its tombstone
  set.Add(Eigen::Vector3f(7, 7, 7));             // id 50
  ASSERT_TRUE(set.Erase(31));
  const std::vector<Slot> by_id = set.SlotsInIdOrder();
  ASSERT_EQ(by_id.size(), set.size());
  for (std::size_t i = 1; i < by_id.size(); ++i) EXPECT_LT(set.id(by_id[i - 1]), set.id(by_id[i]));

  const PointSet ordered = set.InIdOrder();
  EXPECT_TRUE(SamePoints(ordered, set));
  EXPECT_EQ(ordered.slot_count(), set.size());
  EXPECT_EQ(ordered.next_id(), set.next_id());
  EXPECT_EQ(ordered.origin(), set.origin());
  EXPECT_EQ(ordered.attributes(), set.attributes());
  EXPECT_EQ(ordered.metadata(), set.metadata());
  PointId expected = 0;
  for (Slot s = 0; s < ordered.slot_count(); ++s, ++expected) {
    if (expected == 31) ++expected;
    EXPECT_EQ(ordered.id(s), expected);
    EXPECT_EQ(ordered.SlotOf(expected), s);
    ExpectSamePointAt(ordered, s, set);
  }
  EXPECT_EQ(ordered.SlotOf(31), kNoSlot);
  EXPECT_TRUE(PointSet().InIdOrder().empty());
}

}  // namespace
}  // namespace scanclean
