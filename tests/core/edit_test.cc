#include "server/core/edit.h"

#include <gtest/gtest.h>

#include <random>

namespace scanclean {
namespace {

PointSet MakeSet(int n, std::uint64_t seed) {
  PointSet set;
  set.EnableColors();
  int a = -1;
  EXPECT_TRUE(set.AddAttribute({"intensity", ScalarType::kUInt16}, &a).ok());
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  for (int i = 0; i < n; ++i) {
    const Slot s = set.Add(Eigen::Vector3f(u(rng), u(rng), u(rng)));
    set.mutable_colors()[s] = Rgba{static_cast<std::uint8_t>(i % 256), 1, 2, 255};
    set.mutable_attribute(a)[s] = i;
  }
  return set;
}

TEST(EditTest, DeltaAppliesAndInvertsToTheOriginal) {
  PointSet set = MakeSet(50, 1);
  const PointSet original = set;
  Edit edit;
  edit.removed = {3, 7, 11};
  edit.changed = GatherPoints(set, std::vector<PointId>{1, 2});
  edit.changed.positions[0] = Eigen::Vector3f(5, 5, 5);
  edit.changed.colors[1] = Rgba{9, 9, 9, 9};
  edit.added = MakeBatchFor(set, 2);
  edit.added.positions = {Eigen::Vector3f(1, 1, 1), Eigen::Vector3f(2, 2, 2)};
  edit.added.colors = {Rgba{}, Rgba{}};
  edit.added.attributes[0] = {100, 200};

  absl::StatusOr<Delta> delta = MakeDelta(set, edit);
  ASSERT_TRUE(delta.ok()) << delta.status();
  EXPECT_EQ(delta->removed.size(), 3u);
  EXPECT_EQ(delta->changed_before.positions[0], original.positions()[original.SlotOf(1)]);
  EXPECT_EQ(delta->added.ids, (std::vector<PointId>{50, 51}));
  EXPECT_EQ(set.size(), 50u);  // MakeDelta does not modify

  ASSERT_TRUE(ApplyDelta(*delta, &set).ok());
  EXPECT_EQ(set.size(), 49u);
  EXPECT_FALSE(set.Contains(7));
  EXPECT_EQ(set.positions()[set.SlotOf(1)], Eigen::Vector3f(5, 5, 5));
  EXPECT_EQ(set.attribute(0)[set.SlotOf(51)], 200.0);

  ASSERT_TRUE(ApplyDelta(InvertDelta(*delta), &set).ok());
  EXPECT_TRUE(SamePoints(set, original));
  // Redo after undo reproduces the edited state, ids included.
  ASSERT_TRUE(ApplyDelta(*delta, &set).ok());
  EXPECT_TRUE(set.Contains(50));
  EXPECT_EQ(set.positions()[set.SlotOf(1)], Eigen::Vector3f(5, 5, 5));
}

TEST(EditTest, RejectsUnknownDuplicateAndMalformedInput) {
  const PointSet set = MakeSet(10, 2);
  Edit unknown;
  unknown.removed = {42};
  EXPECT_EQ(MakeDelta(set, unknown).status().code(), absl::StatusCode::kInvalidArgument);

  Edit twice;
  twice.removed = {1, 1};
  EXPECT_EQ(MakeDelta(set, twice).status().code(), absl::StatusCode::kInvalidArgument);

  Edit removed_and_changed;
  removed_and_changed.removed = {1};
  removed_and_changed.changed = GatherPoints(set, std::vector<PointId>{1});
  EXPECT_EQ(MakeDelta(set, removed_and_changed).status().code(),
            absl::StatusCode::kInvalidArgument);

  Edit wrong_schema;
  wrong_schema.added = MakeBatchFor(set, 1);
  wrong_schema.added.positions = {Eigen::Vector3f::Zero()};
  // colours and the attribute column are missing
  EXPECT_EQ(MakeDelta(set, wrong_schema).status().code(), absl::StatusCode::kInvalidArgument);

  Edit nan;
  nan.added = MakeBatchFor(set, 1);
  nan.added.positions = {Eigen::Vector3f(NAN, 0, 0)};
  nan.added.colors = {Rgba{}};
  nan.added.attributes[0] = {0};
  EXPECT_EQ(MakeDelta(set, nan).status().code(), absl::StatusCode::kInvalidArgument);

  Edit extra_column;
  extra_column.changed = GatherPoints(set, std::vector<PointId>{2});
  extra_column.changed.normals = {Eigen::Vector3f::UnitZ()};  // the set has no normals
  EXPECT_EQ(MakeDelta(set, extra_column).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(EditTest, ColumnAddingEditIsUndoneByDroppingTheColumn) {
  PointSet set = MakeSet(5, 3);
  const PointSet original = set;
  Edit edit;
  edit.add_columns = kNormalColumn;
  edit.changed = GatherPoints(set, set.LiveIds());
  edit.changed.normals.assign(5, Eigen::Vector3f::UnitZ());
  absl::StatusOr<Delta> delta = MakeDelta(set, edit);
  ASSERT_TRUE(delta.ok()) << delta.status();
  ASSERT_TRUE(ApplyDelta(*delta, &set).ok());
  ASSERT_TRUE(set.has_normals());
  EXPECT_EQ(set.normals()[0], Eigen::Vector3f::UnitZ());
  ASSERT_TRUE(ApplyDelta(InvertDelta(*delta), &set).ok());
  EXPECT_FALSE(set.has_normals());
  EXPECT_TRUE(SamePoints(set, original));

  // Adding a column the set already has is an error.
  set.EnableNormals();
  EXPECT_EQ(MakeDelta(set, edit).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(EditTest, EmptyEditGivesEmptyDelta) {
  const PointSet set = MakeSet(3, 4);
  absl::StatusOr<Delta> delta = MakeDelta(set, Edit{});
  ASSERT_TRUE(delta.ok());
  EXPECT_TRUE(delta->empty());
  EXPECT_EQ(delta->point_count(), 0u);
}

TEST(EditTest, RandomEditSequencesUndoToTheStart) {
  PointSet set = MakeSet(200, 5);
  const PointSet original = set;
  std::mt19937_64 rng(99);
  std::vector<Delta> applied;
  for (int round = 0; round < 40; ++round) {
    std::vector<PointId> live = set.LiveIds();
    std::shuffle(live.begin(), live.end(), rng);
    Edit edit;
    const std::size_t n_remove = rng() % 8;
    const std::size_t n_change = rng() % 8;
    for (std::size_t i = 0; i < n_remove && i < live.size(); ++i) edit.removed.push_back(live[i]);
    std::vector<PointId> changed;
    for (std::size_t i = n_remove; i < n_remove + n_change && i < live.size(); ++i) {
      changed.push_back(live[i]);
    }
    edit.changed = GatherPoints(set, changed);
    for (auto& p : edit.changed.positions) p += Eigen::Vector3f(0.1f, 0, 0);
    edit.added = MakeBatchFor(set, 3);
    for (int i = 0; i < 3; ++i) {
      edit.added.positions.push_back(Eigen::Vector3f(round, i, 0));
      edit.added.colors.push_back(Rgba{});
      edit.added.attributes[0].push_back(round);
    }
    absl::StatusOr<Delta> delta = MakeDelta(set, edit);
    ASSERT_TRUE(delta.ok()) << delta.status();
    ASSERT_TRUE(ApplyDelta(*delta, &set).ok());
    applied.push_back(*std::move(delta));
    if (round % 10 == 9) set.Compact();  // slots move; ids must not
  }
  for (auto it = applied.rbegin(); it != applied.rend(); ++it) {
    ASSERT_TRUE(ApplyDelta(InvertDelta(*it), &set).ok());
  }
  EXPECT_TRUE(SamePoints(set, original));
}

}  // namespace
}  // namespace scanclean
