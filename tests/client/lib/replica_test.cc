// The client replica (client/lib/replica.h) fed hand-made Watch events: snapshots, deltas in
// version order, resyncs, and the malformed streams it must refuse.
#include "client/lib/replica.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <vector>

#include "proto/wire/wire_codec.h"
#include "scanclean/v1/scanclean.pb.h"
#include "server/core/edit.h"
#include "server/core/point_set.h"

namespace scanclean::client {
namespace {

namespace v1 = ::scanclean::v1;

PointSet MakeScan(int n) {
  PointSet set(Eigen::Vector3d(100.0, 200.0, 0.0));
  set.EnableColors();
  EXPECT_TRUE(set.AddAttribute({"label", ScalarType::kUInt8}).ok());
  for (int i = 0; i < n; ++i) {
    const Slot s = set.Add(Eigen::Vector3f(0.1f * i, 0.02f * (i % 7), 0.0f));
    set.mutable_colors()[s] = Rgba{static_cast<std::uint8_t>(i), 10, 20, 255};
    set.mutable_attribute(0)[s] = i % 3;
  }
  return set;
}

// The events of a snapshot of `set` at `version`, its points in chunks of `chunk` slots.
std::vector<v1::WatchEvent> Snapshot(const PointSet& set, std::uint64_t version,
                                     std::size_t chunk) {
  std::vector<v1::WatchEvent> events(1);
  v1::SnapshotBegin* begin = events[0].mutable_snapshot_begin();
  begin->set_version(version);
  begin->set_point_count(set.size());
  wire::FillSchema(set, begin->mutable_schema());
  for (Slot s = 0; s < set.slot_count(); s += chunk) {
    events.emplace_back();
    wire::PackSlotRange(set, s, std::min<Slot>(set.slot_count(), s + chunk),
                        events.back().mutable_snapshot_points());
  }
  events.emplace_back();
  events.back().mutable_snapshot_end()->set_version(version);
  return events;
}

// The delta that erases `ids` from `set` at `version`, applied to `set` too.
v1::WatchEvent EraseDelta(PointSet* set, std::vector<PointId> ids, std::uint64_t version) {
  Edit edit;
  edit.removed = std::move(ids);
  absl::StatusOr<Delta> delta = MakeDelta(*set, edit);
  EXPECT_TRUE(delta.ok()) << delta.status();
  delta->version = version;
  EXPECT_TRUE(ApplyDelta(*delta, set).ok());
  v1::WatchEvent event;
  wire::PackDelta(*delta, event.mutable_delta());
  return event;
}

TEST(ReplicaTest, ASnapshotInChunksThenDeltasInOrderFollowTheSession) {
  PointSet session = MakeScan(50);
  Replica replica;
  EXPECT_FALSE(replica.ready());
  for (const v1::WatchEvent& e : Snapshot(session, 3, 16)) {
    ASSERT_TRUE(replica.Apply(e).ok());
  }
  ASSERT_TRUE(replica.Matches(3));
  EXPECT_TRUE(SamePoints(replica.points(), session));
  ASSERT_TRUE(replica.Apply(EraseDelta(&session, {4, 5, 6}, 4)).ok());
  ASSERT_TRUE(replica.Apply(EraseDelta(&session, {40}, 5)).ok());
  EXPECT_TRUE(replica.Matches(5));
  EXPECT_EQ(replica.points().size(), 46u);
  EXPECT_TRUE(SamePoints(replica.points(), session));
  EXPECT_EQ(replica.snapshots(), 1u);
  EXPECT_EQ(replica.deltas(), 2u);
}

TEST(ReplicaTest, ADeltaOutOfOrderOrBeforeASnapshotIsRefused) {
  PointSet session = MakeScan(10);
  Replica replica;
  PointSet ahead = session;
  const v1::WatchEvent early = EraseDelta(&ahead, {1}, 1);
  EXPECT_EQ(replica.Apply(early).code(), absl::StatusCode::kFailedPrecondition);
  for (const v1::WatchEvent& e : Snapshot(session, 0, 4)) ASSERT_TRUE(replica.Apply(e).ok());
  const v1::WatchEvent skipped = EraseDelta(&session, {2}, 2);  // version 1 never sent
  EXPECT_EQ(replica.Apply(skipped).code(), absl::StatusCode::kDataLoss);
  EXPECT_FALSE(replica.ready());
}

TEST(ReplicaTest, AResyncDropsAPartialSnapshotAndTheNextSnapshotReplacesThePoints) {
  const PointSet first = MakeScan(30);
  PointSet second = MakeScan(12);
  Replica replica;
  std::vector<v1::WatchEvent> events = Snapshot(first, 7, 8);
  for (std::size_t i = 0; i + 1 < events.size(); ++i) ASSERT_TRUE(replica.Apply(events[i]).ok());
  v1::WatchEvent resync;
  resync.mutable_resync()->set_version(7);
  ASSERT_TRUE(replica.Apply(resync).ok());
  EXPECT_FALSE(replica.ready());
  // The end of the abandoned snapshot no longer matches anything.
  EXPECT_FALSE(replica.Apply(events.back()).ok());
  for (const v1::WatchEvent& e : Snapshot(second, 9, 5)) ASSERT_TRUE(replica.Apply(e).ok());
  EXPECT_TRUE(replica.Matches(9));
  EXPECT_TRUE(SamePoints(replica.points(), second));
  EXPECT_EQ(replica.resyncs(), 1u);
}

TEST(ReplicaTest, ASnapshotShortOfItsAnnouncedPointsIsDataLoss) {
  const PointSet session = MakeScan(20);
  Replica replica;
  std::vector<v1::WatchEvent> events = Snapshot(session, 1, 8);
  events.erase(events.begin() + 1);  // the first chunk goes missing
  absl::Status last;
  for (const v1::WatchEvent& e : events) last = replica.Apply(e);
  EXPECT_EQ(last.code(), absl::StatusCode::kDataLoss);
  EXPECT_FALSE(replica.ready());
}

}  // namespace
}  // namespace scanclean::client
