#include "server/session/session.h"

#include <gtest/gtest.h>

#include <array>
#include <atomic>
#include <cmath>
#include <mutex>
#include <set>
#include <thread>

#include "server/tools/registry.h"
#include "tests/session/session_test_util.h"

namespace scanclean {
namespace {

using testing::AddEdit;
using testing::FullLattice;
using testing::MoveEdit;
using testing::RemoveEdit;

std::unique_ptr<Session> NewSession(PointSet points, Session::Options options = {}) {
  return Session::Create("s-test", "test", std::move(points), 0, nullptr, options);
}

PointSet PointsOf(const Session& session) { return session.Snapshot().first; }

// Every live point is found by a box query over everything: the grid matches the points.
std::size_t CountThroughGrid(const Session& session) {
  std::size_t n = 0;
  session.Read("", [&](const SessionView& view) {
    Eigen::AlignedBox3f all(Eigen::Vector3f::Constant(-1e9f), Eigen::Vector3f::Constant(1e9f));
    view.grid.ForEachInBox(view.points, all, [&](Slot s) { n += view.points.is_live(s) ? 1 : 0; });
  });
  return n;
}

TEST(SessionTest, VersionsIncreaseByOnePerNonEmptyEdit) {
  auto session = NewSession(FullLattice(6));
  EXPECT_EQ(session->version(), 0u);
  for (PointId id = 0; id < 5; ++id) {
    absl::StatusOr<ApplyResult> r = session->Apply(RemoveEdit({id}), "erase", "a");
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_EQ(r->version, id + 1u);
    EXPECT_EQ(r->removed, 1u);
    EXPECT_EQ(r->points, 216u - id - 1);
  }
  absl::StatusOr<ApplyResult> empty = session->Apply(Edit{});
  ASSERT_TRUE(empty.ok());
  EXPECT_EQ(empty->version, 5u);
  EXPECT_EQ(session->version(), 5u);
  EXPECT_EQ(session->Summary().undo_depth, 5u);
}

TEST(SessionTest, UndoRedoRoundTripToIdenticalPoints) {
  auto session = NewSession(FullLattice(6));
  const PointSet initial = PointsOf(*session);
  ASSERT_TRUE(session->Apply(RemoveEdit({1, 2, 3, 50})).ok());
  ASSERT_TRUE(session->Apply(MoveEdit(PointsOf(*session), {10, 11, 12}, {0.5f, 0, 0})).ok());
  ASSERT_TRUE(session->Apply(AddEdit(initial, 7, {3, 3, 3})).ok());
  const PointSet edited = PointsOf(*session);
  EXPECT_EQ(edited.size(), 216u - 4 + 7);

  for (int i = 0; i < 3; ++i) ASSERT_TRUE(session->Undo().ok());
  EXPECT_EQ(session->version(), 6u);  // undo makes new versions
  EXPECT_TRUE(SamePoints(PointsOf(*session), initial));
  EXPECT_EQ(CountThroughGrid(*session), initial.size());
  EXPECT_EQ(session->Undo().status().code(), absl::StatusCode::kFailedPrecondition);

  for (int i = 0; i < 3; ++i) ASSERT_TRUE(session->Redo().ok());
  EXPECT_EQ(session->version(), 9u);
  EXPECT_TRUE(SamePoints(PointsOf(*session), edited));
  EXPECT_EQ(CountThroughGrid(*session), edited.size());
  EXPECT_EQ(session->Redo().status().code(), absl::StatusCode::kFailedPrecondition);
}

TEST(SessionTest, NewEditClearsRedo) {
  auto session = NewSession(FullLattice(4));
  ASSERT_TRUE(session->Apply(RemoveEdit({1})).ok());
  ASSERT_TRUE(session->Apply(RemoveEdit({2})).ok());
  ASSERT_TRUE(session->Undo().ok());
  EXPECT_EQ(session->Summary().redo_depth, 1u);
  ASSERT_TRUE(session->Apply(RemoveEdit({3})).ok());
  EXPECT_EQ(session->Summary().redo_depth, 0u);
  EXPECT_EQ(session->Redo().status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(session->Summary().undo_depth, 2u);
}

TEST(SessionTest, HistoryBudgetDropsTheOldestEntries) {
  PointSet points = FullLattice(10);
  // Measure one single-point removal, then allow about three of them.
  std::size_t one = 0;
  {
    auto probe = NewSession(points);
    const std::size_t before = probe->MemoryBytes();
    ASSERT_TRUE(probe->Apply(RemoveEdit({0})).ok());
    one = probe->MemoryBytes() - before;
  }
  Session::Options options;
  options.history_budget_bytes = 3 * one + one / 2;
  options.delta_log_max_deltas = 0;
  auto session = NewSession(points, options);
  for (PointId id = 0; id < 10; ++id) ASSERT_TRUE(session->Apply(RemoveEdit({id})).ok());
  EXPECT_EQ(session->Summary().undo_depth, 3u);
  // The three newest edits come back, the older ones stay applied.
  for (int i = 0; i < 3; ++i) ASSERT_TRUE(session->Undo().ok());
  EXPECT_EQ(session->Undo().status().code(), absl::StatusCode::kFailedPrecondition);
  const PointSet now = PointsOf(*session);
  for (PointId id = 0; id < 7; ++id) EXPECT_FALSE(now.Contains(id)) << id;
  for (PointId id = 7; id < 10; ++id) EXPECT_TRUE(now.Contains(id)) << id;
}

TEST(SessionTest, DeltaLogWindowByCount) {
  Session::Options options;
  options.delta_log_max_deltas = 3;
  auto session = NewSession(FullLattice(4), options);
  for (PointId id = 0; id < 5; ++id) ASSERT_TRUE(session->Apply(RemoveEdit({id})).ok());
  std::vector<std::shared_ptr<const Delta>> deltas;
  ASSERT_TRUE(session->DeltasSince(2, &deltas));
  ASSERT_EQ(deltas.size(), 3u);
  EXPECT_EQ(deltas[0]->version, 3u);
  EXPECT_EQ(deltas[2]->version, 5u);
  EXPECT_EQ(deltas[0]->removed.ids, std::vector<PointId>{2});
  ASSERT_TRUE(session->DeltasSince(4, &deltas));
  ASSERT_EQ(deltas.size(), 1u);
  ASSERT_TRUE(session->DeltasSince(5, &deltas));
  EXPECT_TRUE(deltas.empty());
  EXPECT_FALSE(session->DeltasSince(1, &deltas));
  EXPECT_FALSE(session->DeltasSince(0, &deltas));
}

TEST(SessionTest, DeltaLogWindowByBytes) {
  Session::Options options;
  options.delta_log_budget_bytes = 1;  // no delta fits
  auto session = NewSession(FullLattice(4), options);
  ASSERT_TRUE(session->Apply(RemoveEdit({0})).ok());
  std::vector<std::shared_ptr<const Delta>> deltas;
  EXPECT_FALSE(session->DeltasSince(0, &deltas));
  EXPECT_TRUE(session->DeltasSince(1, &deltas));
}

TEST(SessionTest, SubscribersSeeEveryDeltaInOrderWithConcurrentAppliers) {
  auto session = NewSession(FullLattice(4));
  std::mutex mu;
  std::vector<std::uint64_t> seen;
  std::size_t added = 0;
  const SubscriberId sub = session->Subscribe([&](const std::shared_ptr<const Delta>& d) {
    std::lock_guard lock(mu);
    seen.push_back(d->version);
    added += d->added.size();
  });
  const PointSet schema = PointsOf(*session);
  constexpr int kThreads = 4;
  constexpr int kEdits = 25;
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < kEdits; ++i) {
        absl::StatusOr<ApplyResult> r =
            session->Apply(AddEdit(schema, 2, {0.01f * t, 0.01f * i, 5.0f}), "add", "t");
        EXPECT_TRUE(r.ok()) << r.status();
      }
    });
  }
  for (auto& th : threads) th.join();
  ASSERT_EQ(seen.size(), static_cast<std::size_t>(kThreads * kEdits));
  for (std::size_t i = 0; i < seen.size(); ++i) EXPECT_EQ(seen[i], i + 1);
  EXPECT_EQ(added, 2u * kThreads * kEdits);
  EXPECT_EQ(session->Summary().points, 64u + 2u * kThreads * kEdits);
  EXPECT_EQ(CountThroughGrid(*session), 64u + 2u * kThreads * kEdits);

  session->Unsubscribe(sub);
  ASSERT_TRUE(session->Apply(RemoveEdit({0})).ok());
  EXPECT_EQ(seen.size(), static_cast<std::size_t>(kThreads * kEdits));
}

TEST(SessionTest, SelectionsAddSubtractClearInvertAndPrune) {
  auto session = NewSession(FullLattice(5));  // spacing 0.1, origin (1000, -2000, 50)
  const Eigen::Vector3d o(1000.0, -2000.0, 50.0);
  Brush low;  // the slab z = 0 (25 points)
  low.center = o + Eigen::Vector3d(0.2, 0.2, 0.0);
  low.half_extents = {1, 1, 0.05};
  absl::StatusOr<std::size_t> n = session->SelectBrush("a", low, SelectOp::kAdd);
  ASSERT_TRUE(n.ok()) << n.status();
  EXPECT_EQ(*n, 25u);
  Brush corner;  // x = 0 column of the slab: 5 points
  corner.center = o;
  corner.half_extents = {0.05, 1, 0.05};
  n = session->SelectBrush("a", corner, SelectOp::kSubtract);
  ASSERT_TRUE(n.ok());
  EXPECT_EQ(*n, 20u);
  EXPECT_EQ(session->GetSelection("b").size(), 0u);  // per client
  EXPECT_EQ(session->InvertSelection("a"), 125u - 20u);
  EXPECT_EQ(session->InvertSelection("a"), 20u);
  const Selection sel = session->GetSelection("a");
  // Erased ids disappear from the selection.
  ASSERT_TRUE(session->Apply(RemoveEdit({sel.ids()[0], sel.ids()[1]})).ok());
  EXPECT_EQ(session->GetSelection("a").size(), 18u);
  EXPECT_EQ(session->ClearSelection("a"), 0u);
  EXPECT_TRUE(session->GetSelection("a").empty());
  Brush bad;
  bad.half_extents = {0, 1, 1};
  EXPECT_EQ(session->SelectBrush("a", bad, SelectOp::kAdd).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(SessionTest, ApplyToolRunsTheEraserOverTheSelection) {
  auto session = NewSession(FullLattice(5));
  Brush brush;
  brush.center = Eigen::Vector3d(1000.0, -2000.0, 50.0);
  brush.half_extents = {0.15, 0.15, 0.15};  // 2 x 2 x 2 corner points
  ASSERT_TRUE(session->SelectBrush("cli", brush, SelectOp::kAdd).ok());
  absl::StatusOr<ToolRequest> request = ParseToolStep("erase scope=selection");
  ASSERT_TRUE(request.ok());
  absl::StatusOr<ApplyResult> r = session->ApplyTool(
      "erase", "cli", [&](const SessionView& view) { return RunTool(*request, view); });
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->removed, 8u);
  EXPECT_EQ(r->points, 117u);
  EXPECT_TRUE(session->GetSelection("cli").empty());
  // Another client's empty selection erases nothing and commits nothing.
  r = session->ApplyTool("erase", "other",
                         [&](const SessionView& view) { return RunTool(*request, view); });
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->version, 1u);
}

TEST(SessionTest, FailingToolOrInvalidEditChangesNothing) {
  auto session = NewSession(FullLattice(4));
  int notified = 0;
  session->Subscribe([&](const std::shared_ptr<const Delta>&) { ++notified; });
  const PointSet before = PointsOf(*session);
  absl::StatusOr<ApplyResult> r =
      session->ApplyTool("broken", "a", [](const SessionView&) -> absl::StatusOr<Edit> {
        return absl::InvalidArgumentError("nope");
      });
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  r = session->ApplyTool("cancelled", "a", [](const SessionView&) -> absl::StatusOr<Edit> {
    return absl::CancelledError("stop");
  });
  EXPECT_EQ(r.status().code(), absl::StatusCode::kCancelled);
  r = session->Apply(RemoveEdit({3, 3}));
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  r = session->Apply(RemoveEdit({9999}));
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(session->version(), 0u);
  EXPECT_EQ(notified, 0);
  EXPECT_EQ(session->Summary().undo_depth, 0u);
  EXPECT_TRUE(SamePoints(PointsOf(*session), before));
}

TEST(SessionTest, CompactionKeepsIdsAndTheGrid) {
  Session::Options options;
  options.compact_tombstone_ratio = 0.25;
  auto session = NewSession(FullLattice(10), options);
  std::vector<PointId> half;
  for (PointId id = 0; id < 1000; id += 2) half.push_back(id);
  ASSERT_TRUE(session->Apply(RemoveEdit(half)).ok());
  session->Read("", [](const SessionView& view) {
    EXPECT_EQ(view.points.slot_count(), view.points.size());  // compacted
  });
  EXPECT_EQ(CountThroughGrid(*session), 500u);
  const PointSet after = PointsOf(*session);
  for (PointId id = 1; id < 1000; id += 2) EXPECT_TRUE(after.Contains(id));
  ASSERT_TRUE(session->Undo().ok());
  EXPECT_TRUE(SamePoints(PointsOf(*session), FullLattice(10)));
  EXPECT_EQ(CountThroughGrid(*session), 1000u);
}

// Creation stores the slots in the Z-order of the grid cells (each cell one run of slots)
// without renumbering ids, and Snapshot gives the points back in id order, i.e. as imported.
TEST(SessionTest, SlotsAreSpatialAndSnapshotsAreInIdOrder) {
  const PointSet input = testing::ShuffledSurface(60, 3);
  auto session = NewSession(input);
  session->Read("", [&](const SessionView& view) {
    const PointSet& points = view.points;
    ASSERT_EQ(points.size(), input.size());
    std::size_t moved = 0;
    for (Slot s = 0; s < points.slot_count(); ++s) moved += points.id(s) != s ? 1 : 0;
    EXPECT_GT(moved, points.size() / 2);
    // Each grid cell's slots are one contiguous run.
    const float cell = view.grid.cell_size();
    const double inv = 1.0f / cell;
    std::set<std::array<long, 3>> done;
    std::array<long, 3> current{};
    for (Slot s = 0; s < points.slot_count(); ++s) {
      const Eigen::Vector3f& p = points.positions()[s];
      const std::array<long, 3> c{static_cast<long>(std::floor(p.x() * inv)),
                                  static_cast<long>(std::floor(p.y() * inv)),
                                  static_cast<long>(std::floor(p.z() * inv))};
      if (s > 0 && c != current) {
        EXPECT_TRUE(done.insert(current).second) << "cell split at slot " << s;
      }
      current = c;
    }
    EXPECT_GT(done.size(), 10u);
  });
  EXPECT_EQ(CountThroughGrid(*session), input.size());
  testing::ExpectIdenticalSlots(PointsOf(*session), input);

  // Edits by id still hit the right points; undo brings back the input exactly.
  std::vector<PointId> some;
  for (PointId id = 0; id < input.size(); id += 5) some.push_back(id);
  ASSERT_TRUE(session->Apply(RemoveEdit(some)).ok());
  ASSERT_TRUE(session->Apply(MoveEdit(PointsOf(*session), {1, 2, 3}, {0, 0, 0.5f})).ok());
  const PointSet edited = PointsOf(*session);
  EXPECT_FALSE(edited.Contains(0) || edited.Contains(5));
  EXPECT_EQ(edited.positions()[edited.SlotOf(2)],
            input.positions()[input.SlotOf(2)] + Eigen::Vector3f(0, 0, 0.5f));
  ASSERT_TRUE(session->Undo().ok());
  ASSERT_TRUE(session->Undo().ok());
  testing::ExpectIdenticalSlots(PointsOf(*session), input);
  EXPECT_EQ(CountThroughGrid(*session), input.size());
}

TEST(SessionTest, ColumnAddingToolUndoes) {
  PointSet plane;
  for (int i = 0; i < 20; ++i) {
    for (int j = 0; j < 20; ++j) plane.Add({0.1f * i, 0.1f * j, 0.0f});
  }
  auto session = NewSession(plane);
  absl::StatusOr<ToolRequest> request = ParseToolStep("normals k=8 viewpoint=0,0,5");
  ASSERT_TRUE(request.ok());
  ASSERT_TRUE(
      session->ApplyTool("normals", "", [&](const SessionView& v) { return RunTool(*request, v); })
          .ok());
  EXPECT_TRUE(session->Summary().has_normals);
  const PointSet with_normals = PointsOf(*session);
  ASSERT_TRUE(session->Undo().ok());
  EXPECT_FALSE(session->Summary().has_normals);
  EXPECT_TRUE(SamePoints(PointsOf(*session), plane));
  ASSERT_TRUE(session->Redo().ok());
  EXPECT_TRUE(SamePoints(PointsOf(*session), with_normals));
}

TEST(SessionTest, MemoryBytesCountsPointsAndHistory) {
  auto session = NewSession(FullLattice(10));
  const std::size_t base = session->MemoryBytes();
  EXPECT_GE(base, 1000u * 40u);  // positions, normals, colours, radii, ids
  std::vector<PointId> ids;
  for (PointId id = 0; id < 100; ++id) ids.push_back(id);
  ASSERT_TRUE(session->Apply(RemoveEdit(ids)).ok());
  EXPECT_GT(session->MemoryBytes(), base);
}

TEST(SessionTest, ClosedSessionRefusesEdits) {
  auto session = NewSession(FullLattice(3));
  session->Close();
  EXPECT_EQ(session->Apply(RemoveEdit({0})).status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(session->Summary().points, 27u);
}

}  // namespace
}  // namespace scanclean
