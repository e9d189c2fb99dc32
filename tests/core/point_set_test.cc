#include "server/core/point_set.h"

#include <random>

#include <gtest/gtest.h>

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
  EXPECT_EQ(set.AddAttribute({"", ScalarType::kFloat32}).code(), absl::StatusCode::kInvalidArgument);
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

}  // namespace
}  // namespace scanclean
