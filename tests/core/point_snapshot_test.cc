// PointSnapshot against the live set it was made from: the same points after every edit, and
// chunks shared wherever the edit wrote nothing.
#include "server/core/point_snapshot.h"

#include <gtest/gtest.h>

#include <random>
#include <set>
#include <vector>

#include "server/core/edit.h"

namespace scanclean {
namespace {

constexpr std::size_t kK = PointSnapshot::kChunkSlots;

// `n` points on a line with every column and one attribute.
PointSet Line(std::size_t n) {
  PointSet set(Eigen::Vector3d(10.0, 20.0, 30.0));
  set.EnableNormals();
  set.EnableColors();
  set.EnableRadii();
  EXPECT_TRUE(set.AddAttribute({"intensity", ScalarType::kUInt16}).ok());
  set.metadata()["scale"] = "0.01";
  for (std::size_t i = 0; i < n; ++i) {
    const Slot s = set.Add(Eigen::Vector3f(0.01f * static_cast<float>(i), 0.0f, 0.0f));
    set.mutable_normals()[s] = Eigen::Vector3f(0, 0, 1);
    set.mutable_colors()[s] = Rgba{static_cast<std::uint8_t>(i), 2, 3, 255};
    set.mutable_radii()[s] = 0.005f;
    set.mutable_attribute(0)[s] = static_cast<double>(i % 1000);
  }
  return set;
}

// Applies `edit` to `live` and returns the slots it wrote (what Session passes to Update).
std::vector<Slot> ApplyAndTouch(const Edit& edit, PointSet* live) {
  absl::StatusOr<Delta> delta = MakeDelta(*live, edit);
  EXPECT_TRUE(delta.ok()) << delta.status();
  std::vector<Slot> touched;
  for (PointId id : delta->removed.ids) touched.push_back(live->SlotOf(id));
  EXPECT_TRUE(ApplyDelta(*delta, live).ok());
  for (PointId id : delta->changed_after.ids) touched.push_back(live->SlotOf(id));
  for (PointId id : delta->added.ids) touched.push_back(live->SlotOf(id));
  return touched;
}

TEST(PointSnapshotTest, HoldsThePointsOfItsSet) {
  const PointSet live = Line(3 * kK + 17);
  auto snap = PointSnapshot::Of(live);
  EXPECT_EQ(snap->size(), live.size());
  EXPECT_EQ(snap->slot_count(), live.slot_count());
  EXPECT_EQ(snap->chunk_count(), 4u);
  EXPECT_EQ(snap->next_id(), live.next_id());
  EXPECT_EQ(snap->metadata(), live.metadata());
  EXPECT_TRUE(SamePoints(snap->ToPointSet(), live));
  const PointSet by_id = snap->ToPointSetInIdOrder();
  EXPECT_TRUE(SamePoints(by_id, live));
  for (Slot s = 1; s < by_id.slot_count(); ++s) ASSERT_LT(by_id.id(s - 1), by_id.id(s));
  EXPECT_EQ(snap->chunk(3).slot_count(), 17u);
  EXPECT_EQ(snap->chunk(3).first_slot(), 3 * kK);
}

TEST(PointSnapshotTest, AnEraseCopiesOnlyTheIdChunksItTouched) {
  PointSet live = Line(4 * kK);
  auto before = PointSnapshot::Of(live);
  Edit erase;
  erase.removed = {live.id(kK + 5), live.id(kK + 6)};
  const std::vector<Slot> touched = ApplyAndTouch(erase, &live);
  auto after = before->Update(live, touched);
  EXPECT_TRUE(SamePoints(after->ToPointSet(), live));
  EXPECT_EQ(after->size(), live.size());
  for (std::size_t c = 0; c < 4; ++c) {
    const auto a = before->chunk(c);
    const auto b = after->chunk(c);
    // Tombstones keep their values: only the ids of chunk 1 are new.
    EXPECT_EQ(a.ids().data() == b.ids().data(), c != 1) << c;
    EXPECT_EQ(a.positions().data(), b.positions().data()) << c;
    EXPECT_EQ(a.normals().data(), b.normals().data()) << c;
    EXPECT_EQ(a.attribute(0).data(), b.attribute(0).data()) << c;
  }
  // The old snapshot is untouched.
  EXPECT_TRUE(before->is_live(kK + 5));
  EXPECT_FALSE(after->is_live(kK + 5));
}

TEST(PointSnapshotTest, AMoveCopiesThePositionChunkAndAnAppendTheTail) {
  PointSet live = Line(2 * kK + 10);
  auto before = PointSnapshot::Of(live);
  Edit move;
  move.changed = GatherPoints(live, std::vector<PointId>{live.id(3)});
  move.changed.positions[0] += Eigen::Vector3f(0, 0, 1);
  move.added = GatherPoints(live, std::vector<PointId>{live.id(4)});
  const std::vector<Slot> touched = ApplyAndTouch(move, &live);
  auto after = before->Update(live, touched);
  EXPECT_TRUE(SamePoints(after->ToPointSet(), live));
  EXPECT_NE(before->chunk(0).positions().data(), after->chunk(0).positions().data());
  EXPECT_EQ(before->chunk(0).normals().data(), after->chunk(0).normals().data());  // same values
  EXPECT_EQ(before->chunk(1).positions().data(), after->chunk(1).positions().data());
  EXPECT_NE(before->chunk(2).ids().data(), after->chunk(2).ids().data());  // one more slot
  EXPECT_EQ(after->slot_count(), 2 * kK + 11);
}

TEST(PointSnapshotTest, AnAddedColumnIsCopiedWhole) {
  PointSet live(Eigen::Vector3d::Zero());
  for (int i = 0; i < 5000; ++i) live.Add(Eigen::Vector3f(static_cast<float>(i), 0, 0));
  auto before = PointSnapshot::Of(live);
  EXPECT_FALSE(before->has_normals());
  Edit normals;
  normals.add_columns = kNormalColumn;
  live.EnableNormals();
  normals.changed = GatherPoints(live, std::vector<PointId>{7});
  live.DisableNormals();
  normals.changed.normals[0] = Eigen::Vector3f(1, 0, 0);
  const std::vector<Slot> touched = ApplyAndTouch(normals, &live);
  auto after = before->Update(live, touched);
  EXPECT_TRUE(after->has_normals());
  EXPECT_EQ(after->chunk(1).normals().size(), 5000 - kK);
  EXPECT_TRUE(SamePoints(after->ToPointSet(), live));
}

// Random erases, moves, additions and undos (restores into old slots): after each one the
// updated snapshot holds exactly the live set, and every earlier snapshot still holds the
// state it was made at.
TEST(PointSnapshotTest, RandomEditsKeepEveryVersionExact) {
  std::mt19937_64 rng(42);
  PointSet live = Line(3 * kK);
  std::vector<std::shared_ptr<const PointSnapshot>> versions{PointSnapshot::Of(live)};
  std::vector<PointSet> states{live};
  std::vector<Delta> history;
  for (int step = 0; step < 60; ++step) {
    const std::vector<PointId> ids = live.LiveIds();
    std::uniform_int_distribution<std::size_t> pick(0, ids.size() - 1);
    Edit edit;
    const int kind = static_cast<int>(rng() % 4);
    std::vector<Slot> touched;
    if (kind == 3 && !history.empty()) {
      Delta undo = InvertDelta(history.back());
      history.pop_back();
      for (PointId id : undo.removed.ids) touched.push_back(live.SlotOf(id));
      ASSERT_TRUE(ApplyDelta(undo, &live).ok());
      for (PointId id : undo.changed_after.ids) touched.push_back(live.SlotOf(id));
      for (PointId id : undo.added.ids) touched.push_back(live.SlotOf(id));
    } else {
      std::set<PointId> chosen;
      for (int i = 0; i < 50; ++i) chosen.insert(ids[pick(rng)]);
      const std::vector<PointId> some(chosen.begin(), chosen.end());
      if (kind == 0) edit.removed = some;
      if (kind == 1) {
        edit.changed = GatherPoints(live, some);
        for (auto& p : edit.changed.positions) p.z() += 0.5f;
        for (auto& c : edit.changed.colors) c.r = 7;
      }
      if (kind >= 2) edit.added = GatherPoints(live, some);
      absl::StatusOr<Delta> delta = MakeDelta(live, edit);
      ASSERT_TRUE(delta.ok()) << delta.status();
      history.push_back(*delta);
      for (PointId id : delta->removed.ids) touched.push_back(live.SlotOf(id));
      ASSERT_TRUE(ApplyDelta(*delta, &live).ok());
      for (PointId id : delta->changed_after.ids) touched.push_back(live.SlotOf(id));
      for (PointId id : delta->added.ids) touched.push_back(live.SlotOf(id));
    }
    versions.push_back(versions.back()->Update(live, touched));
    states.push_back(live);
    ASSERT_TRUE(SamePoints(versions.back()->ToPointSet(), live)) << step;
    ASSERT_EQ(versions.back()->next_id(), live.next_id());
  }
  for (std::size_t v = 0; v < versions.size(); ++v) {
    EXPECT_TRUE(SamePoints(versions[v]->ToPointSet(), states[v])) << v;
  }
}

TEST(PointSnapshotTest, EmptySet) {
  const PointSet empty(Eigen::Vector3d(1, 2, 3));
  auto snap = PointSnapshot::Of(empty);
  EXPECT_TRUE(snap->empty());
  EXPECT_EQ(snap->chunk_count(), 0u);
  EXPECT_TRUE(snap->ToPointSet().empty());
  EXPECT_EQ(snap->ToPointSet().origin(), Eigen::Vector3d(1, 2, 3));
}

}  // namespace
}  // namespace scanclean
