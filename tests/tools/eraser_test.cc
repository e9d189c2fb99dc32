#include "server/tools/eraser.h"

#include <gtest/gtest.h>

#include <random>

#include "server/core/edit.h"
#include "server/tools/registry.h"
#include "server/tools/scope.h"
#include "tests/tools/tool_test_util.h"

namespace scanclean {
namespace {

using testing::Lattice;
using testing::OracleIdsInBrush;
using testing::RandomBrush;
using testing::RandomCube;
using testing::ViewFixture;

absl::StatusOr<Edit> EraseInBrush(const ViewFixture& f, const Brush& brush,
                                  const Interrupter* interrupter = nullptr) {
  ToolScope scope;
  scope.kind = ToolScope::Kind::kBrush;
  scope.brush = brush;
  const std::vector<Slot> slots = ResolveScope(f.view(), scope);
  return ErasePoints(f.view(), slots, EraseOptions{}, interrupter);
}

std::vector<PointId> Sorted(std::vector<PointId> ids) {
  std::sort(ids.begin(), ids.end());
  return ids;
}

// 1. Analytic reference: on the unit lattice a box of half extent 2 around (4.5, 4.5, 4.5)
// holds the 4^3 points with coordinates 3..6, a sphere of radius 1 around a lattice point
// holds it and its 6 face neighbours.
TEST(EraserTest, LatticeBoxAndSphereRemoveTheKnownPoints) {
  ViewFixture f(Lattice(10));
  Brush box;
  box.center = {4.5, 4.5, 4.5};
  box.half_extents = {2, 2, 2};
  absl::StatusOr<Edit> edit = EraseInBrush(f, box);
  ASSERT_TRUE(edit.ok()) << edit.status();
  ASSERT_EQ(edit->removed.size(), 64u);
  for (PointId id : edit->removed) {
    const Eigen::Vector3f p = f.points.positions()[f.points.SlotOf(id)];
    for (int i = 0; i < 3; ++i) {
      EXPECT_GE(p[i], 3.0f);
      EXPECT_LE(p[i], 6.0f);
    }
  }
  EXPECT_TRUE(edit->changed.empty());
  EXPECT_TRUE(edit->added.empty());
  EXPECT_EQ(edit->add_columns, 0u);

  Brush sphere;
  sphere.shape = BrushShape::kEllipsoid;
  sphere.center = {5, 5, 5};
  sphere.half_extents = {1, 1, 1};
  edit = EraseInBrush(f, sphere);
  ASSERT_TRUE(edit.ok());
  EXPECT_EQ(edit->removed.size(), 7u);
}

// 2. Property: over random rotated boxes and ellipsoids (and a far-away origin), the eraser
// removes exactly the ids a brute-force scan finds inside the brush.
TEST(EraserTest, RemovesExactlyTheIdsInsideRandomBrushes) {
  const Eigen::Vector3d origin(500000.25, 4200000.5, 120.0);
  PointSet set = RandomCube(20000, 7, origin);
  // Tombstone a few points: they must never be reported.
  for (PointId id = 0; id < 20000; id += 13) set.Erase(id);
  ViewFixture f(std::move(set));
  std::mt19937_64 rng(42);
  std::size_t total = 0;
  for (int trial = 0; trial < 200; ++trial) {
    const Brush brush = RandomBrush(rng, origin);
    absl::StatusOr<Edit> edit = EraseInBrush(f, brush);
    ASSERT_TRUE(edit.ok()) << edit.status();
    const std::vector<PointId> expected = OracleIdsInBrush(f.points, brush);
    ASSERT_EQ(Sorted(edit->removed), expected) << "trial " << trial;
    total += expected.size();
  }
  EXPECT_GT(total, 10000u);  // the brushes did hold points
}

// 3. Edge cases.
TEST(EraserTest, EmptySetGivesEmptyEdit) {
  ViewFixture f((PointSet()));
  Brush brush;
  absl::StatusOr<Edit> edit = EraseInBrush(f, brush);
  ASSERT_TRUE(edit.ok());
  EXPECT_TRUE(edit->empty());
  edit = ErasePoints(f.view(), {}, EraseOptions{});
  ASSERT_TRUE(edit.ok());
  EXPECT_TRUE(edit->empty());
}

TEST(EraserTest, OnePoint) {
  PointSet set;
  set.Add({0.5f, 0.5f, 0.5f});
  ViewFixture f(std::move(set));
  Brush inside;
  inside.center = {0.5, 0.5, 0.5};
  inside.half_extents = {0.1, 0.1, 0.1};
  absl::StatusOr<Edit> edit = EraseInBrush(f, inside);
  ASSERT_TRUE(edit.ok());
  EXPECT_EQ(edit->removed, std::vector<PointId>{0});
  Brush outside = inside;
  outside.center = {2, 2, 2};
  edit = EraseInBrush(f, outside);
  ASSERT_TRUE(edit.ok());
  EXPECT_TRUE(edit->empty());
}

TEST(EraserTest, ScopeAllRemovesEverything) {
  ViewFixture f(Lattice(5));
  absl::StatusOr<ToolRequest> request = ParseToolStep("erase scope=all");
  ASSERT_TRUE(request.ok()) << request.status();
  absl::StatusOr<Edit> edit = RunTool(*request, f.view());
  ASSERT_TRUE(edit.ok());
  EXPECT_EQ(Sorted(edit->removed), Sorted(f.points.LiveIds()));
  PointSet copy = f.points;
  absl::StatusOr<Delta> delta = MakeDelta(copy, *edit);
  ASSERT_TRUE(delta.ok());
  ASSERT_TRUE(ApplyDelta(*delta, &copy).ok());
  EXPECT_TRUE(copy.empty());
}

TEST(EraserTest, DuplicatePositionsAreAllRemoved) {
  PointSet set;
  for (int i = 0; i < 5; ++i) set.Add({1, 1, 1});
  for (int i = 0; i < 3; ++i) set.Add({3, 3, 3});
  ViewFixture f(std::move(set));
  Brush brush;
  brush.center = {1, 1, 1};
  brush.half_extents = {0.5, 0.5, 0.5};
  absl::StatusOr<Edit> edit = EraseInBrush(f, brush);
  ASSERT_TRUE(edit.ok());
  EXPECT_EQ(Sorted(edit->removed), (std::vector<PointId>{0, 1, 2, 3, 4}));
}

TEST(EraserTest, RepeatedAndDeadSlotsAreIgnored) {
  PointSet set = Lattice(3);
  set.Erase(4);
  ViewFixture f(std::move(set));
  const std::vector<Slot> slots = {1, 1, 4, 7, 1000};
  absl::StatusOr<Edit> edit = ErasePoints(f.view(), slots, EraseOptions{});
  ASSERT_TRUE(edit.ok());
  EXPECT_EQ(edit->removed, (std::vector<PointId>{1, 7}));
}

TEST(EraserTest, SelectionScopeRemovesTheLiveSelectedIds) {
  PointSet set = Lattice(4);
  ViewFixture f(std::move(set));
  f.selection = Selection({3, 9, 27, 40});
  f.points.Erase(9);  // selected but erased since: skipped
  f.grid.Build(f.points);
  absl::StatusOr<ToolRequest> request = ParseToolStep("erase scope=selection");
  ASSERT_TRUE(request.ok());
  absl::StatusOr<Edit> edit = RunTool(*request, f.view());
  ASSERT_TRUE(edit.ok());
  EXPECT_EQ(edit->removed, (std::vector<PointId>{3, 27, 40}));
}

// 4. Invalid input.
TEST(EraserTest, InvalidBrushIsInvalidArgument) {
  ViewFixture f(Lattice(3));
  ToolRequest request;
  request.tool = "erase";
  request.scope.kind = ToolScope::Kind::kBrush;
  request.scope.brush.half_extents = {1, 0, 1};
  EXPECT_EQ(RunTool(request, f.view()).status().code(), absl::StatusCode::kInvalidArgument);
  request.scope.brush.half_extents = {1, 1, 1};
  request.scope.brush.center = {std::nan(""), 0, 0};
  EXPECT_EQ(RunTool(request, f.view()).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ParseToolStep("erase brush=box:0,0,0,0,1,1").status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ParseToolStep("erase brush=cone:0,0,0,1,1,1").status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ParseToolStep("erase strength=2").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(Validate(EraseOptions{}).ok());
}

// 5. Determinism: same input, same output, whatever the grid's cell size.
TEST(EraserTest, DeterministicAcrossRunsAndGridResolutions) {
  const Eigen::Vector3d origin(10, 20, 30);
  ViewFixture coarse(RandomCube(5000, 3, origin), 0.5f);
  ViewFixture fine(RandomCube(5000, 3, origin), 0.02f);
  std::mt19937_64 rng(9);
  for (int trial = 0; trial < 20; ++trial) {
    const Brush brush = RandomBrush(rng, origin);
    absl::StatusOr<Edit> a = EraseInBrush(coarse, brush);
    absl::StatusOr<Edit> b = EraseInBrush(coarse, brush);
    absl::StatusOr<Edit> c = EraseInBrush(fine, brush);
    ASSERT_TRUE(a.ok() && b.ok() && c.ok());
    EXPECT_EQ(a->removed, b->removed);
    EXPECT_EQ(a->removed, c->removed);
  }
}

// 6. Cancellation: a pre-cancelled token gives CANCELLED and no edit; the input is untouched.
TEST(EraserTest, PreCancelledReturnsCancelledAndChangesNothing) {
  ViewFixture f(Lattice(6));
  const PointSet before = f.points;
  Interrupter interrupter;
  interrupter.Cancel();
  Brush brush;
  brush.center = {2, 2, 2};
  absl::StatusOr<Edit> edit = EraseInBrush(f, brush, &interrupter);
  EXPECT_EQ(edit.status().code(), absl::StatusCode::kCancelled);
  absl::StatusOr<ToolRequest> request = ParseToolStep("erase brush=box:2,2,2,1,1,1");
  ASSERT_TRUE(request.ok());
  EXPECT_EQ(RunTool(*request, f.view(), &interrupter).status().code(),
            absl::StatusCode::kCancelled);
  EXPECT_TRUE(SamePoints(before, f.points));
  EXPECT_EQ(before.slot_count(), f.points.slot_count());
}

// 7. Invariants: applied, the edit leaves every point outside the brush with its id and
// values, and removes only points inside.
TEST(EraserTest, PointsOutsideTheBrushAreUntouched) {
  const Eigen::Vector3d origin(1, 2, 3);
  ViewFixture f(RandomCube(3000, 11, origin));
  Brush brush;
  brush.shape = BrushShape::kEllipsoid;
  brush.center = origin;
  brush.half_extents = {0.6, 0.3, 0.4};
  brush.rotation =
      Eigen::Quaterniond(Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 1, 0).normalized()));
  absl::StatusOr<Edit> edit = EraseInBrush(f, brush);
  ASSERT_TRUE(edit.ok());
  ASSERT_FALSE(edit->removed.empty());
  PointSet after = f.points;
  absl::StatusOr<Delta> delta = MakeDelta(after, *edit);
  ASSERT_TRUE(delta.ok());
  ASSERT_TRUE(ApplyDelta(*delta, &after).ok());
  EXPECT_EQ(after.size(), f.points.size() - edit->removed.size());
  for (Slot s = 0; s < f.points.slot_count(); ++s) {
    const PointId id = f.points.id(s);
    const bool inside = testing::OracleContains(brush, f.points.ToWorld(f.points.positions()[s]));
    EXPECT_EQ(after.Contains(id), !inside) << id;
    if (!inside) {
      EXPECT_EQ(after.positions()[after.SlotOf(id)], f.points.positions()[s]);
    }
  }
  EXPECT_EQ(after.next_id(), f.points.next_id());
}

}  // namespace
}  // namespace scanclean
