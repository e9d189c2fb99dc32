// A running tool holds the session's writer lock; readers of the committed version and of the
// live state must not wait for it (they wait for a commit at most).
#include <gtest/gtest.h>

#include <chrono>
#include <future>
#include <thread>

#include "server/session/session.h"
#include "tests/session/session_test_util.h"

namespace scanclean {
namespace {

using testing::FullLattice;
using testing::RemoveEdit;

constexpr auto kPatience = std::chrono::seconds(30);

// Runs `fn` on another thread; true when it finished within kPatience (a read that waited
// for the blocked tool would never finish).
template <typename Fn>
bool FinishesWhileBlocked(Fn fn) {
  auto done = std::async(std::launch::async, std::move(fn));
  return done.wait_for(kPatience) == std::future_status::ready;
}

TEST(SessionIsolationTest, ReadsDoNotWaitForARunningTool) {
  std::shared_ptr<Session> session = Session::Create("s-iso", "iso", FullLattice(6));
  ASSERT_TRUE(session->Apply(RemoveEdit({0, 1})).ok());
  std::promise<void> started;
  std::promise<void> release;
  std::shared_future<void> released = release.get_future().share();
  auto tool = std::async(std::launch::async, [&] {
    return session->ApplyTool("blocker", "a", [&](const SessionView& view) -> absl::StatusOr<Edit> {
      started.set_value();
      released.wait();
      Edit edit;
      edit.removed = {view.points.id(view.points.slot_count() - 1)};
      return edit;
    });
  });
  started.get_future().wait();

  EXPECT_TRUE(FinishesWhileBlocked([&] { EXPECT_EQ(session->version(), 1u); }));
  EXPECT_TRUE(FinishesWhileBlocked([&] {
    const SessionSummary summary = session->Summary();
    EXPECT_EQ(summary.points, 214u);
    EXPECT_EQ(summary.undo_depth, 1u);
  }));
  EXPECT_TRUE(FinishesWhileBlocked([&] {
    auto [points, version] = session->Snapshot();
    EXPECT_EQ(version, 1u);
    EXPECT_EQ(points.size(), 214u);
  }));
  EXPECT_TRUE(FinishesWhileBlocked([&] {
    std::vector<std::shared_ptr<const Delta>> deltas;
    EXPECT_TRUE(session->DeltasSince(0, &deltas));
    EXPECT_EQ(deltas.size(), 1u);
  }));
  EXPECT_TRUE(FinishesWhileBlocked([&] {
    session->Read("b", [](const SessionView& view) { EXPECT_EQ(view.points.size(), 214u); });
  }));
  EXPECT_TRUE(FinishesWhileBlocked([&] {
    Brush brush;
    brush.center = Eigen::Vector3d(1000.25, -1999.75, 50.25);
    brush.half_extents = {0.1, 0.1, 0.1};
    EXPECT_TRUE(session->SelectBrush("b", brush, SelectOp::kAdd).ok());
  }));
  EXPECT_TRUE(FinishesWhileBlocked([&] { EXPECT_GT(session->MemoryBytes(), 0u); }));

  release.set_value();
  absl::StatusOr<ApplyResult> result = tool.get();
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->version, 2u);
  EXPECT_EQ(session->Committed()->summary.version, 2u);
  EXPECT_EQ(session->Committed()->points->size(), 213u);
}

// The committed version follows every commit exactly (points, summary, origin).
TEST(SessionIsolationTest, CommittedStateFollowsEveryCommit) {
  std::shared_ptr<Session> session = Session::Create("s-iso", "iso", FullLattice(5));
  const Eigen::Vector3d origin = session->Committed()->origin;
  EXPECT_EQ(origin, Eigen::Vector3d(1000.0, -2000.0, 50.0));
  for (PointId id = 0; id < 40; id += 4) {
    ASSERT_TRUE(session->Apply(RemoveEdit({id, id + 1})).ok());
    if (id % 8 == 0) {
      ASSERT_TRUE(session->Undo().ok());
    }
    const std::shared_ptr<const CommittedState> state = session->Committed();
    PointSet live;
    session->Read("", [&](const SessionView& view) { live = view.points; });
    EXPECT_TRUE(SamePoints(state->points->ToPointSet(), live));
    EXPECT_EQ(state->summary.points, live.size());
    EXPECT_EQ(state->summary.version, session->version());
  }
}

}  // namespace
}  // namespace scanclean
