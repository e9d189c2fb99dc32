// End-to-end tests of the gRPC service: a real server on 127.0.0.1:0 in this process, real
// stubs, the client library's replicas checked against the session's own state.
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "client/lib/replica.h"
#include "client/lib/session_handle.h"
#include "proto/wire/wire_codec.h"
#include "server/core/brush.h"
#include "server/core/io/point_file.h"
#include "server/core/sample_scan.h"
#include "server/service/progress.h"
#include "server/service/scanclean_service.h"
#include "server/service/service_core.h"
#include "server/service/status_map.h"
#include "server/service/tool_run.h"
#include "server/session/session_manager.h"
#include "server/tools/registry.h"
#include "tests/service/test_server.h"

namespace scanclean {
namespace {

using client::Scope;
using client::SessionHandle;
using client::WatchStream;
using std::chrono::milliseconds;
using std::chrono::seconds;

using testing::kWait;
using testing::Sample;
using testing::TestServer;

// Live points of `set` inside `brush` (the oracle for erase counts).
std::size_t CountInBrush(const PointSet& set, const Brush& brush) {
  const BrushVolume volume(brush, set.origin());
  std::size_t n = 0;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s) && volume.Contains(set.positions()[s])) ++n;
  }
  return n;
}

// A random brush centred on a random live point.
Brush RandomBrush(const PointSet& set, std::mt19937_64& rng, double min_r, double max_r) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::vector<Slot> live;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) live.push_back(s);
  }
  Brush b;
  b.shape = u(rng) < 0.5 ? BrushShape::kBox : BrushShape::kEllipsoid;
  const Slot pick =
      live.empty() ? 0 : live[static_cast<std::size_t>(u(rng) * live.size()) % live.size()];
  b.center = live.empty() ? Eigen::Vector3d::Zero() : set.ToWorld(set.positions()[pick]);
  b.half_extents =
      Eigen::Vector3d(min_r + (max_r - min_r) * u(rng), min_r + (max_r - min_r) * u(rng),
                      min_r + (max_r - min_r) * u(rng));
  b.rotation =
      Eigen::Quaterniond(u(rng) - 0.5, u(rng) - 0.5, u(rng) - 0.5, u(rng) - 0.5).normalized();
  return b;
}

void ExpectContiguous(const std::vector<std::uint64_t>& versions, std::uint64_t first,
                      std::uint64_t last) {
  ASSERT_EQ(versions.size(), last - first + 1);
  for (std::size_t i = 0; i < versions.size(); ++i) EXPECT_EQ(versions[i], first + i);
}

TEST(StatusMapTest, KeepsEveryCodeAndCapsTheMessage) {
  const absl::StatusCode codes[] = {
      absl::StatusCode::kCancelled,          absl::StatusCode::kUnknown,
      absl::StatusCode::kInvalidArgument,    absl::StatusCode::kDeadlineExceeded,
      absl::StatusCode::kNotFound,           absl::StatusCode::kAlreadyExists,
      absl::StatusCode::kPermissionDenied,   absl::StatusCode::kResourceExhausted,
      absl::StatusCode::kFailedPrecondition, absl::StatusCode::kAborted,
      absl::StatusCode::kOutOfRange,         absl::StatusCode::kUnimplemented,
      absl::StatusCode::kInternal,           absl::StatusCode::kUnavailable,
      absl::StatusCode::kDataLoss,           absl::StatusCode::kUnauthenticated};
  const grpc::StatusCode expected[] = {grpc::StatusCode::CANCELLED,
                                       grpc::StatusCode::UNKNOWN,
                                       grpc::StatusCode::INVALID_ARGUMENT,
                                       grpc::StatusCode::DEADLINE_EXCEEDED,
                                       grpc::StatusCode::NOT_FOUND,
                                       grpc::StatusCode::ALREADY_EXISTS,
                                       grpc::StatusCode::PERMISSION_DENIED,
                                       grpc::StatusCode::RESOURCE_EXHAUSTED,
                                       grpc::StatusCode::FAILED_PRECONDITION,
                                       grpc::StatusCode::ABORTED,
                                       grpc::StatusCode::OUT_OF_RANGE,
                                       grpc::StatusCode::UNIMPLEMENTED,
                                       grpc::StatusCode::INTERNAL,
                                       grpc::StatusCode::UNAVAILABLE,
                                       grpc::StatusCode::DATA_LOSS,
                                       grpc::StatusCode::UNAUTHENTICATED};
  for (std::size_t i = 0; i < std::size(codes); ++i) {
    const grpc::Status s = service::ToGrpcStatus(absl::Status(codes[i], "why"));
    EXPECT_EQ(s.error_code(), expected[i]) << i;
    EXPECT_EQ(s.error_message(), "why");
  }
  EXPECT_TRUE(service::ToGrpcStatus(absl::OkStatus()).ok());
  // Capped on a UTF-8 boundary: "é" is two bytes.
  std::string long_message;
  for (int i = 0; i < 2000; ++i) long_message += "\xC3\xA9";
  const grpc::Status capped = service::ToGrpcStatus(absl::InvalidArgumentError(long_message), 101);
  EXPECT_LE(capped.error_message().size(), 101u);
  EXPECT_EQ(capped.error_message().substr(capped.error_message().size() - 3), "...");
  const std::string body = capped.error_message().substr(0, capped.error_message().size() - 3);
  EXPECT_EQ(body.size() % 2, 0u);
  EXPECT_EQ(body, long_message.substr(0, body.size()));
}

TEST(ServiceTest, CancelledToolIsNotAppliedAndMapsToCancelled) {
  auto manager = SessionManager::Open({});
  ASSERT_TRUE(manager.ok());
  auto points = MakeSampleScan({.points = 1000});
  ASSERT_TRUE(points.ok());
  auto session = (*manager)->Create("c", std::move(*points));
  ASSERT_TRUE(session.ok());
  auto request = MakeToolRequest("erase", {{"scope", "all"}});
  ASSERT_TRUE(request.ok());
  Interrupter interrupter;
  interrupter.Cancel();
  auto result = service::RunToolRequest(session->get(), *request, "t", &interrupter,
                                        std::chrono::system_clock::time_point::max());
  ASSERT_FALSE(result.ok());
  EXPECT_EQ(service::ToGrpcStatus(result.status()).error_code(), grpc::StatusCode::CANCELLED);
  EXPECT_EQ((*session)->version(), 0u);
  // A deadline in the past: DEADLINE_EXCEEDED, nothing applied.
  Interrupter fresh;
  result = service::RunToolRequest(session->get(), *request, "t", &fresh,
                                   std::chrono::system_clock::now() - seconds(1));
  ASSERT_FALSE(result.ok());
  EXPECT_EQ(service::ToGrpcStatus(result.status()).error_code(),
            grpc::StatusCode::DEADLINE_EXCEEDED);
  EXPECT_EQ((*session)->version(), 0u);
}

TEST(ServiceTest, UploadDownloadRoundTrip) {
  TestServer server;
  SampleScanOptions o;
  o.points = 90000;
  o.normals = true;
  o.seed = 7;
  auto original = MakeSampleScan(o);
  ASSERT_TRUE(original.ok());
  auto bytes = WritePointBuffer(*original, PointFormat::kPly);
  ASSERT_TRUE(bytes.ok()) << bytes.status();
  // Small chunks: many data messages.
  auto session = SessionHandle::UploadBytes(server.channel(), *bytes, "scan.ply", "round", 50000);
  ASSERT_TRUE(session.ok()) << session.status();
  auto info = session->Info();
  ASSERT_TRUE(info.ok());
  EXPECT_EQ(info->point_count(), original->size());
  EXPECT_TRUE(info->schema().has_normals());
  EXPECT_TRUE(info->schema().has_colors());
  ASSERT_EQ(info->schema().attributes_size(), 1);
  EXPECT_EQ(info->schema().attributes(0).name(), "label");

  // What the server holds equals what a local reader makes of the same bytes.
  auto local =
      ReadPointBuffer(std::span<const std::uint8_t>(
                          reinterpret_cast<const std::uint8_t*>(bytes->data()), bytes->size()),
                      "scan.ply");
  ASSERT_TRUE(local.ok());
  EXPECT_TRUE(SamePoints(server.State(session->id()).first, *local));

  for (PointFormat format : {PointFormat::kPly, PointFormat::kPcd}) {
    auto down = session->DownloadBytes(format);
    ASSERT_TRUE(down.ok()) << down.status();
    EXPECT_GT(down->size(), 2u << 20);  // several 1 MiB chunks
    auto back =
        ReadPointBuffer(std::span<const std::uint8_t>(
                            reinterpret_cast<const std::uint8_t*>(down->data()), down->size()),
                        format == PointFormat::kPly ? "back.ply" : "back.pcd");
    ASSERT_TRUE(back.ok()) << back.status();
    EXPECT_TRUE(SamePoints(*back, *local, 1e-6f)) << FormatName(format);
  }
}

// One editor (Edit stream for erases, unary undo/redo), two watchers from the start.
TEST(ServiceTest, TwoWatchersFollowOneEditorExactly) {
  TestServer server;
  v1::SampleScan sample = Sample(20000, 3);
  auto session = SessionHandle::Create(server.channel(), "edit", &sample);
  ASSERT_TRUE(session.ok()) << session.status();
  session->set_client("editor");
  WatchStream w1(server.channel(), session->id());
  WatchStream w2(server.channel(), session->id());
  ASSERT_TRUE(w1.WaitForVersion(0, kWait));
  ASSERT_TRUE(w2.WaitForVersion(0, kWait));

  auto stub = server.stub();
  grpc::ClientContext context;
  auto stream = stub->Edit(&context);
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::uint64_t version = 0;
  int erases = 0, undos = 0, redos = 0;
  for (int step = 0; step < 100; ++step) {
    const double r = u(rng);
    if (r < 0.6 || version == 0) {
      auto [before, v] = server.State(session->id());
      ASSERT_EQ(v, version);
      const Brush brush = RandomBrush(before, rng, 0.05, 0.2);
      const std::size_t expected = CountInBrush(before, brush);
      v1::ToolRequest request;
      client::FillToolRequest(session->id(), 1000 + step, "erase", {}, Scope::InBrush(brush),
                              "editor", &request);
      ASSERT_TRUE(stream->Write(request));
      v1::ToolResponse response;
      ASSERT_TRUE(stream->Read(&response));
      ASSERT_EQ(response.error_code(), 0) << response.error_message();
      EXPECT_EQ(response.request_id(), 1000u + step);
      EXPECT_EQ(response.removed(), expected);
      if (expected > 0) {
        EXPECT_EQ(response.version(), version + 1);
        version = response.version();
      } else {
        EXPECT_EQ(response.version(), version);
      }
      ++erases;
    } else if (r < 0.8) {
      auto result = session->Undo();
      if (result.ok()) {
        EXPECT_EQ(result->version, version + 1);
        version = result->version;
        ++undos;
      } else {
        EXPECT_EQ(result.status().code(), absl::StatusCode::kFailedPrecondition);
      }
    } else {
      auto result = session->Redo();
      if (result.ok()) {
        EXPECT_EQ(result->version, version + 1);
        version = result->version;
        ++redos;
      } else {
        EXPECT_EQ(result.status().code(), absl::StatusCode::kFailedPrecondition);
      }
    }
  }
  stream->WritesDone();
  EXPECT_TRUE(stream->Finish().ok());
  EXPECT_GT(undos, 0);
  EXPECT_GT(redos, 0);
  EXPECT_GT(version, 50u);

  auto [state, final_version] = server.State(session->id());
  ASSERT_EQ(final_version, version);
  for (WatchStream* w : {&w1, &w2}) {
    ASSERT_TRUE(w->WaitForVersion(version, kWait)) << w->status();
    EXPECT_TRUE(w->status().ok()) << w->status();
    w->WithReplica([&](const client::Replica& replica) {
      EXPECT_TRUE(replica.Matches(version));
      EXPECT_TRUE(SamePoints(replica.points(), state));
      EXPECT_EQ(replica.points().size(), state.size());
      EXPECT_EQ(replica.snapshots(), 1u);
      EXPECT_EQ(replica.resyncs(), 0u);
    });
    ExpectContiguous(w->delta_versions(), 1, version);
  }
}

TEST(ServiceTest, LateJoinerCatchesUpFromASnapshot) {
  TestServer server;
  v1::SampleScan sample = Sample(10000, 5);
  auto session = SessionHandle::Create(server.channel(), "late", &sample);
  ASSERT_TRUE(session.ok()) << session.status();
  std::mt19937_64 rng(2);
  std::uint64_t version = 0;
  auto erase = [&] {
    auto [before, v] = server.State(session->id());
    Brush brush = RandomBrush(before, rng, 0.1, 0.2);
    auto result = session->Apply("erase", {}, Scope::InBrush(brush));
    ASSERT_TRUE(result.ok()) << result.status();
    version = result->version;
  };
  for (int i = 0; i < 10; ++i) erase();
  ASSERT_GT(version, 5u);

  WatchStream late(server.channel(), session->id());
  ASSERT_TRUE(late.WaitForVersion(version, kWait)) << late.status();
  const std::uint64_t joined_at = version;
  for (int i = 0; i < 5; ++i) erase();
  ASSERT_TRUE(late.WaitForVersion(version, kWait)) << late.status();
  auto [state, v] = server.State(session->id());
  late.WithReplica([&](const client::Replica& r) {
    EXPECT_TRUE(SamePoints(r.points(), state));
    EXPECT_EQ(r.snapshots(), 1u);
  });
  ExpectContiguous(late.delta_versions(), joined_at + 1, version);

  // A viewer that already holds version - 3 gets just the three deltas, no snapshot.
  auto stub = server.stub();
  grpc::ClientContext context;
  v1::WatchRequest request;
  request.set_session(session->id());
  request.set_from_version(version - 3);
  auto reader = stub->Watch(&context, request);
  for (std::uint64_t expect = version - 2; expect <= version; ++expect) {
    v1::WatchEvent event;
    ASSERT_TRUE(reader->Read(&event));
    ASSERT_TRUE(event.has_delta()) << event.DebugString().substr(0, 200);
    EXPECT_EQ(event.delta().version(), expect);
  }
  context.TryCancel();
  reader->Finish();
}

// The ids of a Watch snapshot in the order they were streamed, and its version.
std::pair<std::vector<PointId>, std::uint64_t> SnapshotIds(v1::ScanClean::Stub* stub,
                                                           const std::string& session,
                                                           bool id_order) {
  grpc::ClientContext context;
  v1::WatchRequest request;
  request.set_session(session);
  request.set_id_order(id_order);
  auto reader = stub->Watch(&context, request);
  std::vector<PointId> ids;
  std::uint64_t version = 0;
  v1::WatchEvent event;
  while (reader->Read(&event)) {
    if (event.has_snapshot_points()) {
      const std::string& bytes = event.snapshot_points().ids();
      EXPECT_EQ(bytes.size(), 4u * event.snapshot_points().count());
      for (std::size_t i = 0; i + 4 <= bytes.size(); i += 4) {
        std::uint32_t id = 0;
        for (int b = 3; b >= 0; --b) id = (id << 8) | static_cast<std::uint8_t>(bytes[i + b]);
        ids.push_back(id);
      }
    }
    if (event.has_snapshot_end()) {
      version = event.snapshot_end().version();
      break;
    }
  }
  context.TryCancel();
  reader->Finish();
  return {ids, version};
}

// Watchers get the session's slot order unless they ask for id order; both hold the same
// points, and the replica built from the slot-order snapshot equals the session.
// --max-watchers-per-session: past the limit a Watch is RESOURCE_EXHAUSTED naming it, other
// sessions are not affected, and a stream that ends makes room for another.
TEST(ServiceTest, WatchersPerSessionAreLimited) {
  service::ServiceOptions options = TestServer::MakeOptions();
  options.max_watchers_per_session = 2;
  TestServer server(options);
  v1::SampleScan sample = Sample(2000, 3);
  auto busy = SessionHandle::Create(server.channel(), "busy", &sample);
  auto other = SessionHandle::Create(server.channel(), "other", &sample);
  ASSERT_TRUE(busy.ok() && other.ok());
  auto first = std::make_unique<WatchStream>(server.channel(), busy->id());
  WatchStream second(server.channel(), busy->id());
  ASSERT_TRUE(first->WaitForVersion(0, kWait)) << first->status();
  ASSERT_TRUE(second.WaitForVersion(0, kWait)) << second.status();

  auto stub = server.stub();
  const auto watch = [&](const std::string& session) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
    v1::WatchRequest request;
    request.set_session(session);
    auto reader = stub->Watch(&context, request);
    v1::WatchEvent event;
    if (!reader->Read(&event)) return reader->Finish();  // refused
    context.TryCancel();  // the snapshot's first message came: accepted
    reader->Finish();
    return grpc::Status::OK;
  };
  const grpc::Status refused = watch(busy->id());
  EXPECT_EQ(refused.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_NE(refused.error_message().find("--max-watchers-per-session"), std::string::npos)
      << refused.error_message();
  EXPECT_TRUE(watch(other->id()).ok());  // another session has room
  first.reset();                         // one stream ends: room for one more
  grpc::Status again = watch(busy->id());
  for (int i = 0; i < 200 && !again.ok(); ++i) {  // until the server has seen it end
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    again = watch(busy->id());
  }
  EXPECT_TRUE(again.ok()) << again.error_message();
}

TEST(ServiceTest, WatchSnapshotsComeInSlotOrderUnlessIdOrderIsAsked) {
  TestServer server;
  v1::SampleScan sample = Sample(20000, 9);
  auto session = SessionHandle::Create(server.channel(), "order", &sample);
  ASSERT_TRUE(session.ok()) << session.status();
  Brush brush;
  brush.center = Eigen::Vector3d(0, 0, 1);
  brush.half_extents = Eigen::Vector3d(0.3, 0.3, 0.3);
  ASSERT_TRUE(session->Apply("erase", {}, Scope::InBrush(brush)).ok());  // tombstones

  auto stub = server.stub();
  auto [slot_ids, slot_version] = SnapshotIds(stub.get(), session->id(), /*id_order=*/false);
  auto [sorted_ids, id_version] = SnapshotIds(stub.get(), session->id(), /*id_order=*/true);
  EXPECT_EQ(slot_version, 1u);
  EXPECT_EQ(id_version, 1u);

  auto live = server.manager().Get(session->id());
  ASSERT_TRUE(live.ok());
  auto [slots, version] = (*live)->Snapshot(Session::SnapshotOrder::kSlots);
  EXPECT_EQ(version, 1u);
  std::vector<PointId> expect_slot_ids;
  for (Slot s = 0; s < slots.slot_count(); ++s) {
    if (slots.is_live(s)) expect_slot_ids.push_back(slots.id(s));
  }
  ASSERT_GT(expect_slot_ids.size(), 10000u);
  EXPECT_EQ(slot_ids, expect_slot_ids);
  // A sample session is spatially ordered, so slot order is not id order.
  EXPECT_FALSE(std::is_sorted(slot_ids.begin(), slot_ids.end()));
  EXPECT_TRUE(std::is_sorted(sorted_ids.begin(), sorted_ids.end()));
  std::vector<PointId> resorted = slot_ids;
  std::sort(resorted.begin(), resorted.end());
  EXPECT_EQ(resorted, sorted_ids);

  WatchStream viewer(server.channel(), session->id());
  ASSERT_TRUE(viewer.WaitForVersion(1, kWait)) << viewer.status();
  auto [state, v] = server.State(session->id());
  viewer.WithReplica([&](const client::Replica& r) { EXPECT_TRUE(SamePoints(r.points(), state)); });
}

TEST(ServiceTest, StalledWatcherIsResyncedWithBoundedMemory) {
  service::ServiceOptions options = TestServer::MakeOptions();
  options.watch_queue_max_bytes = 512u << 10;
  options.watch_queue_max_deltas = 10000;
  TestServer server(options);
  v1::SampleScan sample = Sample(60000, 9);
  auto session = SessionHandle::Create(server.channel(), "slow", &sample);
  ASSERT_TRUE(session.ok()) << session.status();

  WatchStream slow(server.channel(), session->id());
  ASSERT_TRUE(slow.WaitForVersion(0, kWait));
  slow.Pause();

  // Big erases and their undos: every undo delta carries the restored points' values.
  auto [initial, v0] = server.State(session->id());
  Brush brush;
  brush.shape = BrushShape::kBox;
  brush.center = Eigen::Vector3d(0.0, 0.0, 0.5);
  brush.half_extents = Eigen::Vector3d(1.2, 1.2, 0.6);
  const std::size_t per_erase = CountInBrush(initial, brush);
  ASSERT_GT(per_erase, 10000u);
  std::uint64_t version = 0;
  std::size_t largest_delta = 0;
  for (int i = 0; i < 60; ++i) {
    auto erased = session->Apply("erase", {}, Scope::InBrush(brush));
    ASSERT_TRUE(erased.ok()) << erased.status();
    ASSERT_EQ(erased->removed, per_erase);
    auto undone = session->Undo();
    ASSERT_TRUE(undone.ok()) << undone.status();
    version = undone->version;
  }
  {
    auto s = server.manager().Get(session->id());
    ASSERT_TRUE(s.ok());
    std::vector<std::shared_ptr<const Delta>> recent;
    (*s)->DeltasSince(version - 2, &recent);
    for (const auto& d : recent) largest_delta = std::max(largest_delta, wire::DeltaBytes(*d));
  }
  // 120 deltas of ~largest_delta bytes were produced while the watcher read nothing.
  const service::ServiceStats stats = server.service().stats();
  EXPECT_GT(120 * largest_delta / 2, 4 * (options.watch_queue_max_bytes + largest_delta));
  EXPECT_LE(stats.watch_queued_peak_bytes, options.watch_queue_max_bytes + largest_delta);
  EXPECT_GE(stats.resyncs, 1u);

  slow.Resume();
  ASSERT_TRUE(slow.WaitForVersion(version, kWait)) << slow.status();
  auto [state, v] = server.State(session->id());
  slow.WithReplica([&](const client::Replica& r) {
    EXPECT_GE(r.resyncs(), 1u);
    EXPECT_GE(r.snapshots(), 2u);
    EXPECT_TRUE(SamePoints(r.points(), state));
  });
  EXPECT_TRUE(slow.status().ok()) << slow.status();
  // Nothing stays queued once the watcher caught up.
  EXPECT_EQ(server.service().stats().watch_queued_bytes, 0u);
}

TEST(ServiceTest, EditStreamAnswersInOrderWithPerRequestErrors) {
  TestServer server;
  v1::SampleScan sample = Sample(5000, 1);
  auto session = SessionHandle::Create(server.channel(), "errs", &sample);
  ASSERT_TRUE(session.ok());
  auto stub = server.stub();
  grpc::ClientContext context;
  auto stream = stub->Edit(&context);
  Brush brush;
  brush.center = Eigen::Vector3d(0, 0, 1);
  brush.half_extents = Eigen::Vector3d(0.3, 0.3, 0.3);
  Brush flat = brush;
  flat.half_extents = Eigen::Vector3d(0.3, 0.0, 0.3);
  std::vector<v1::ToolRequest> requests(5);
  client::FillToolRequest(session->id(), 1, "erase", {}, Scope::InBrush(brush), "", &requests[0]);
  client::FillToolRequest(session->id(), 2, "no-such-tool", {}, Scope::All(), "", &requests[1]);
  client::FillToolRequest("missing", 3, "erase", {}, Scope::All(), "", &requests[2]);
  client::FillToolRequest(session->id(), 4, "erase", {}, Scope::InBrush(flat), "", &requests[3]);
  brush.center = Eigen::Vector3d(0, 0, -1);
  client::FillToolRequest(session->id(), 5, "erase", {}, Scope::InBrush(brush), "", &requests[4]);
  // Pipelined: all written before any response is read.
  for (const auto& r : requests) ASSERT_TRUE(stream->Write(r));
  stream->WritesDone();
  std::vector<v1::ToolResponse> responses;
  v1::ToolResponse response;
  while (stream->Read(&response)) responses.push_back(response);
  ASSERT_TRUE(stream->Finish().ok());
  ASSERT_EQ(responses.size(), 5u);
  for (std::size_t i = 0; i < 5; ++i) EXPECT_EQ(responses[i].request_id(), i + 1);
  EXPECT_EQ(responses[0].error_code(), 0);
  EXPECT_EQ(responses[0].version(), 1u);
  EXPECT_EQ(responses[1].error_code(), static_cast<int>(grpc::StatusCode::INVALID_ARGUMENT));
  EXPECT_NE(responses[1].error_message().find("no-such-tool"), std::string::npos);
  EXPECT_EQ(responses[2].error_code(), static_cast<int>(grpc::StatusCode::NOT_FOUND));
  EXPECT_EQ(responses[3].error_code(), static_cast<int>(grpc::StatusCode::INVALID_ARGUMENT));
  EXPECT_NE(responses[3].error_message().find("scope.brush"), std::string::npos);
  EXPECT_EQ(responses[4].error_code(), 0);
  EXPECT_EQ(responses[4].version(), 2u);
}

// A wire request that names no scope does not erase everything: the eraser's scope policy is
// the server's, whatever the client sends; an explicit Scope{all} or scope=all does.
TEST(ServiceTest, EraseWithoutAScopeIsRefused) {
  TestServer server;
  v1::SampleScan sample = Sample(2000, 3);
  auto session = SessionHandle::Create(server.channel(), "unscoped", &sample);
  ASSERT_TRUE(session.ok()) << session.status();
  auto before = session->Info();
  ASSERT_TRUE(before.ok());
  const std::uint64_t points = before->point_count();
  ASSERT_GT(points, 0u);
  const absl::StatusOr<client::ToolResult> refused = session->Apply("erase", {});
  ASSERT_EQ(refused.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(refused.status().message().find("scope=all"), std::string::npos);
  EXPECT_EQ(session->Apply("spray", {}).status().code(), absl::StatusCode::kInvalidArgument);
  auto info = session->Info();
  ASSERT_TRUE(info.ok());
  EXPECT_EQ(info->point_count(), points);
  EXPECT_EQ(info->version(), 0u);
  auto named = session->Apply("erase", {{"scope", "all"}});
  ASSERT_TRUE(named.ok()) << named.status();
  EXPECT_EQ(named->removed, points);
  ASSERT_TRUE(session->Undo().ok());
  auto field = session->Apply("erase", {}, Scope::All());
  ASSERT_TRUE(field.ok()) << field.status();
  EXPECT_EQ(field->removed, points);
}

// The tool's counters (ApplyResult::stats) reach the client unchanged, from Apply and from
// the Edit stream, and equal those of the same tool run in-process on an identical session.
TEST(ServiceTest, ToolStatsTravelWithTheResponse) {
  TestServer server;
  v1::SampleScan sample = Sample(4000, 11);
  auto remote = SessionHandle::Create(server.channel(), "stats-remote", &sample);
  auto local = SessionHandle::Create(server.channel(), "stats-local", &sample);
  ASSERT_TRUE(remote.ok()) << remote.status();
  ASSERT_TRUE(local.ok()) << local.status();

  auto smoothed = remote->Apply("smooth", {}, Scope::All());
  ASSERT_TRUE(smoothed.ok()) << smoothed.status();
  auto session = server.manager().Get(local->id());
  ASSERT_TRUE(session.ok()) << session.status();
  auto request = MakeToolRequest("smooth", {});
  ASSERT_TRUE(request.ok()) << request.status();
  auto direct = service::RunToolRequest(session->get(), *request, "direct", nullptr,
                                        std::chrono::system_clock::now() + seconds(60));
  ASSERT_TRUE(direct.ok()) << direct.status();
  ASSERT_FALSE(direct->stats.empty());
  EXPECT_EQ(smoothed->stats, direct->stats);
  EXPECT_EQ(smoothed->changed, direct->changed);
  ASSERT_TRUE(smoothed->stats.contains("projected"));
  EXPECT_GT(smoothed->stats.at("projected"), 0.0);
  // The scale the smoother chose from the data, and its noise estimate (world units).
  for (const char* key : {"h_min", "h_p50", "h_max", "noise", "scale_regions"}) {
    ASSERT_TRUE(smoothed->stats.contains(key)) << key;
    EXPECT_GT(smoothed->stats.at(key), 0.0) << key;
  }
  EXPECT_LE(smoothed->stats.at("h_min"), smoothed->stats.at("h_p50"));
  EXPECT_LE(smoothed->stats.at("h_p50"), smoothed->stats.at("h_max"));
  EXPECT_EQ(smoothed->stats.at("projected") + smoothed->stats.at("not_converged") +
                smoothed->stats.at("plane_fallback") + smoothed->stats.at("unchanged"),
            static_cast<double>(smoothed->points));

  // The Edit stream fills the same map; undo has no tool counters.
  auto stub = server.stub();
  grpc::ClientContext context;
  auto stream = stub->Edit(&context);
  v1::ToolRequest wire_request;
  client::FillToolRequest(remote->id(), 7, "smooth", {}, Scope::All(), "", &wire_request);
  ASSERT_TRUE(stream->Write(wire_request));
  stream->WritesDone();
  v1::ToolResponse response;
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_TRUE(stream->Finish().ok());
  EXPECT_EQ(response.error_code(), 0) << response.error_message();
  EXPECT_EQ(response.request_id(), 7u);
  ASSERT_TRUE(response.stats().contains("projected"));
  EXPECT_EQ(response.stats().size(), direct->stats.size());
  auto undone = remote->Undo();
  ASSERT_TRUE(undone.ok()) << undone.status();
  EXPECT_TRUE(undone->stats.empty());
}

TEST(ServiceTest, ErrorCodes) {
  service::ServiceOptions options = TestServer::MakeOptions();
  options.max_upload_bytes = 100000;
  TestServer server(options);
  auto stub = server.stub();
  v1::SampleScan sample = Sample(2000, 1);
  auto session = SessionHandle::Create(server.channel(), "codes", &sample);
  ASSERT_TRUE(session.ok());

  // NOT_FOUND: unknown session.
  {
    grpc::ClientContext c;
    v1::GetSessionRequest r;
    r.set_session("nope");
    v1::SessionInfo info;
    EXPECT_EQ(stub->GetSession(&c, r, &info).error_code(), grpc::StatusCode::NOT_FOUND);
    auto handle = SessionHandle::Open(server.channel(), "nope");
    EXPECT_EQ(handle.status().code(), absl::StatusCode::kNotFound);
  }
  // INVALID_ARGUMENT naming the field.
  {
    grpc::ClientContext c;
    v1::GetSessionRequest r;
    v1::SessionInfo info;
    grpc::Status s = stub->GetSession(&c, r, &info);
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_NE(s.error_message().find("session"), std::string::npos);
  }
  {
    auto result = session->Apply("erase", {{"bogus", "1"}});
    EXPECT_EQ(result.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(result.status().message().find("bogus"), std::string::npos);
  }
  {
    grpc::ClientContext c;
    v1::DownloadRequest r;
    r.set_session(session->id());
    auto reader = stub->Download(&c, r);
    v1::DownloadChunk chunk;
    EXPECT_FALSE(reader->Read(&chunk));
    grpc::Status s = reader->Finish();
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_NE(s.error_message().find("format"), std::string::npos);
  }
  {
    grpc::ClientContext c;
    v1::SelectRequest r;
    r.set_session(session->id());
    v1::SelectResponse resp;
    grpc::Status s = stub->Select(&c, r, &resp);
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_NE(s.error_message().find("op"), std::string::npos);
  }
  {
    // Malformed file: INVALID_ARGUMENT from the reader, nothing created.
    auto bad =
        SessionHandle::UploadBytes(server.channel(), "ply\nformat nonsense\n", "x.ply", "bad");
    EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument) << bad.status();
  }
  {
    // A stream that ends short of its announced size is not parsed.
    grpc::ClientContext c;
    v1::UploadResponse resp;
    auto writer = stub->Upload(&c, &resp);
    v1::UploadRequest header;
    header.mutable_header()->set_file_name("short.xyz");
    header.mutable_header()->set_total_bytes(1000);
    writer->Write(header);
    v1::UploadRequest part;
    part.set_data("0 0 0\n1 1 1\n");
    writer->Write(part);
    writer->WritesDone();
    grpc::Status s = writer->Finish();
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_NE(s.error_message().find("header.total_bytes"), std::string::npos);
  }
  // FAILED_PRECONDITION: nothing to undo / redo.
  EXPECT_EQ(session->Undo().status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(session->Redo().status().code(), absl::StatusCode::kFailedPrecondition);
  // RESOURCE_EXHAUSTED: over the upload limit, announced or not.
  {
    std::string big(150000, ' ');
    auto over = SessionHandle::UploadBytes(server.channel(), big, "big.xyz", "big", 10000);
    EXPECT_EQ(over.status().code(), absl::StatusCode::kResourceExhausted) << over.status();
    grpc::ClientContext c;
    v1::UploadResponse resp;
    auto writer = stub->Upload(&c, &resp);
    v1::UploadRequest header;
    header.mutable_header()->set_file_name("big.xyz");  // no total_bytes announced
    writer->Write(header);
    v1::UploadRequest part;
    part.set_data(std::string(60000, ' '));
    writer->Write(part);
    writer->Write(part);
    writer->WritesDone();
    EXPECT_EQ(writer->Finish().error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  }
  // ALREADY_EXISTS from the manager passes through.
  EXPECT_EQ(SessionHandle::Create(server.channel(), "codes").status().code(),
            absl::StatusCode::kAlreadyExists);
  // UNAVAILABLE: an open watch is ended by shutdown, and new calls are refused.
  WatchStream watch(server.channel(), session->id());
  ASSERT_TRUE(watch.WaitForVersion(0, kWait));
  server.service().BeginShutdown();
  for (int i = 0; i < 600 && !watch.ended(); ++i) std::this_thread::sleep_for(milliseconds(50));
  ASSERT_TRUE(watch.ended());
  EXPECT_EQ(watch.status().code(), absl::StatusCode::kUnavailable) << watch.status();
  EXPECT_EQ(session->Info().status().code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(session->Apply("erase", {}, Scope::All()).status().code(),
            absl::StatusCode::kUnavailable);
  EXPECT_EQ(SessionHandle::Open(server.channel(), session->id()).status().code(),
            absl::StatusCode::kUnavailable);
}

TEST(ServiceTest, CancellingAnEditStreamEndsItCancelled) {
  TestServer server;
  v1::SampleScan sample = Sample(50000, 4);
  auto session = SessionHandle::Create(server.channel(), "cancel", &sample);
  ASSERT_TRUE(session.ok());
  auto stub = server.stub();
  grpc::ClientContext context;
  auto stream = stub->Edit(&context);
  for (int i = 0; i < 8; ++i) {
    v1::ToolRequest r;
    client::FillToolRequest(session->id(), i, "normals", {{"k", "16"}}, Scope::All(), "", &r);
    stream->Write(r);
  }
  context.TryCancel();
  v1::ToolResponse response;
  while (stream->Read(&response)) {
  }
  EXPECT_EQ(stream->Finish().error_code(), grpc::StatusCode::CANCELLED);
  // The session stays usable (this call queues behind whatever the stream left on the
  // session's strand), and the runs still queued at the cancel were dropped.
  auto result = session->Apply("erase", {}, Scope::All());
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->points, 0u);
  EXPECT_LT(result->version, 9u);
}

TEST(ServiceTest, SelectionScopedErase) {
  TestServer server;
  v1::SampleScan sample = Sample(8000, 6);
  auto session = SessionHandle::Create(server.channel(), "sel", &sample);
  ASSERT_TRUE(session.ok());
  session->set_client("alice");
  Brush a;
  a.center = Eigen::Vector3d(0, 0, 1);
  a.half_extents = Eigen::Vector3d(0.4, 0.4, 0.4);
  Brush b = a;
  b.center = Eigen::Vector3d(0, 0, -1);
  auto [state, v] = server.State(session->id());
  const std::size_t in_a = CountInBrush(state, a), in_b = CountInBrush(state, b);
  ASSERT_GT(in_a, 0u);
  auto n = session->Select(client::SelectAction::kAdd, a);
  ASSERT_TRUE(n.ok()) << n.status();
  EXPECT_EQ(*n, in_a);
  n = session->Select(client::SelectAction::kAdd, b);
  ASSERT_TRUE(n.ok());
  EXPECT_EQ(*n, in_a + in_b);
  n = session->Select(client::SelectAction::kSubtract, b);
  ASSERT_TRUE(n.ok());
  EXPECT_EQ(*n, in_a);
  // Another client's selection is separate (empty): nothing erased for bob.
  SessionHandle bob = *session;
  bob.set_client("bob");
  auto erased = bob.Apply("erase", {}, Scope::Selected());
  ASSERT_TRUE(erased.ok()) << erased.status();
  EXPECT_EQ(erased->removed, 0u);
  erased = session->Apply("erase", {}, Scope::Selected());
  ASSERT_TRUE(erased.ok()) << erased.status();
  EXPECT_EQ(erased->removed, in_a);
  EXPECT_EQ(erased->points, state.size() - in_a);
}

TEST(ServiceTest, ListAndDeleteSessions) {
  TestServer server;
  auto a = SessionHandle::Create(server.channel(), "a");
  auto b = SessionHandle::Create(server.channel(), "b");
  ASSERT_TRUE(a.ok() && b.ok());
  auto stub = server.stub();
  {
    grpc::ClientContext c;
    v1::ListSessionsResponse list;
    ASSERT_TRUE(stub->ListSessions(&c, {}, &list).ok());
    ASSERT_EQ(list.sessions_size(), 2);
    EXPECT_EQ(list.sessions(0).name(), "a");
    EXPECT_EQ(list.sessions(1).name(), "b");
  }
  ASSERT_TRUE(a->Delete().ok());
  EXPECT_EQ(a->Delete().code(), absl::StatusCode::kNotFound);
  {
    grpc::ClientContext c;
    v1::ListSessionsResponse list;
    ASSERT_TRUE(stub->ListSessions(&c, {}, &list).ok());
    ASSERT_EQ(list.sessions_size(), 1);
    EXPECT_EQ(list.sessions(0).id(), b->id());
  }
  {
    grpc::ClientContext c;
    v1::ListToolsResponse tools;
    ASSERT_TRUE(stub->ListTools(&c, {}, &tools).ok());
    bool has_erase = false;
    for (const auto& t : tools.tools()) has_erase = has_erase || t.name() == "erase";
    EXPECT_TRUE(has_erase);
  }
}

// The thinning of tool progress, driven directly: exact binary fractions and an interval long
// enough that only the step, a stage change and completion let reports through.
TEST(ProgressSinkTest, ThinsClampsAndKeepsFractionsIncreasingPerStage) {
  service::ServiceOptions options = TestServer::MakeOptions();
  options.progress_min_interval_ms = 1e9;
  options.progress_min_step = 0.25;
  service::ServiceCore core(nullptr, options);
  Interrupter interrupter(service::MakeProgressSink(&core, "s-none", 7, "normals"));
  const auto published = [&] { return core.Stats().progress_events; };
  ReportProgress(&interrupter, "knn", 0.125);  // a new stage: published
  EXPECT_EQ(published(), 1u);
  ReportProgress(&interrupter, "knn", 0.25);   // +0.125 < step
  ReportProgress(&interrupter, "knn", 0.125);  // not increasing
  EXPECT_EQ(published(), 1u);
  ReportProgress(&interrupter, "knn", 0.375);  // +0.25
  EXPECT_EQ(published(), 2u);
  ReportProgress(&interrupter, "knn", 0.5);
  ReportProgress(&interrupter, "knn", 0.5);
  EXPECT_EQ(published(), 2u);
  ReportProgress(&interrupter, "knn", 0.625);  // +0.25 from 0.375
  EXPECT_EQ(published(), 3u);
  ReportProgress(&interrupter, "knn", 1.0);  // completion always goes out
  EXPECT_EQ(published(), 4u);
  ReportProgress(&interrupter, "knn", 1.0);  // but only once
  ReportProgress(&interrupter, "knn", 0.75);
  EXPECT_EQ(published(), 4u);
  ReportProgress(&interrupter, "fit", std::nan(""));  // new stage, NaN clamps to 0
  EXPECT_EQ(published(), 5u);
  ReportProgress(&interrupter, "fit", -3.0);  // clamps to 0: not increasing
  EXPECT_EQ(published(), 5u);
  ReportProgress(&interrupter, "fit", 7.0);  // clamps to 1: completion
  EXPECT_EQ(published(), 6u);
  ReportProgress(&interrupter, "fit", 1.5);
  EXPECT_EQ(published(), 6u);
}

// A watcher sees the progress of a long normals run between the delta before it and its own
// delta, and deltas stay contiguous and in order around it.
TEST(ServiceTest, WatchersSeeProgressOfALongToolBetweenDeltas) {
  TestServer server;
  v1::SampleScan sample = Sample(200000, 7);
  auto session = SessionHandle::Create(server.channel(), "progress", &sample);
  ASSERT_TRUE(session.ok()) << session.status();
  WatchStream follower(server.channel(), session->id());
  ASSERT_TRUE(follower.WaitForVersion(0, kWait)) << follower.status();

  auto stub = server.stub();
  grpc::ClientContext watch_context;
  v1::WatchRequest watch_request;
  watch_request.set_session(session->id());
  auto reader = stub->Watch(&watch_context, watch_request);
  v1::WatchEvent event;
  bool snapshot_done = false;
  while (!snapshot_done && reader->Read(&event)) snapshot_done = event.has_snapshot_end();
  ASSERT_TRUE(snapshot_done);

  Brush top;
  top.center = Eigen::Vector3d(0, 0, 1);
  top.half_extents = Eigen::Vector3d(0.2, 0.2, 0.2);
  Brush bottom = top;
  bottom.center = Eigen::Vector3d(0, 0, -1);
  grpc::ClientContext edit_context;
  auto edits = stub->Edit(&edit_context);
  std::vector<v1::ToolRequest> requests(3);
  client::FillToolRequest(session->id(), 1, "erase", {}, Scope::InBrush(top), "", &requests[0]);
  client::FillToolRequest(session->id(), 2, "normals", {}, Scope::All(), "", &requests[1]);
  client::FillToolRequest(session->id(), 3, "erase", {}, Scope::InBrush(bottom), "", &requests[2]);
  for (const auto& r : requests) ASSERT_TRUE(edits->Write(r));  // pipelined
  edits->WritesDone();
  v1::ToolResponse response;
  std::vector<v1::ToolResponse> responses;
  while (edits->Read(&response)) responses.push_back(response);
  ASSERT_TRUE(edits->Finish().ok());
  ASSERT_EQ(responses.size(), 3u);
  for (std::size_t i = 0; i < 3; ++i) {
    ASSERT_EQ(responses[i].error_code(), 0) << responses[i].error_message();
    ASSERT_EQ(responses[i].version(), i + 1);
  }

  // Events up to the last delta, in arrival order.
  std::vector<v1::WatchEvent> events;
  while (reader->Read(&event)) {
    events.push_back(event);
    if (event.has_delta() && event.delta().version() == 3) break;
  }
  watch_context.TryCancel();
  reader->Finish();

  std::vector<std::uint64_t> delta_versions;
  std::size_t progress_seen = 0;
  std::map<std::string, double> last_fraction;
  for (const v1::WatchEvent& e : events) {
    ASSERT_TRUE(e.has_delta() || e.has_progress()) << e.DebugString();
    if (e.has_delta()) {
      delta_versions.push_back(e.delta().version());
      continue;
    }
    const v1::ProgressEvent& p = e.progress();
    // Only the normals run reports, and only after the first erase's delta and before its
    // own delta.
    EXPECT_EQ(delta_versions, std::vector<std::uint64_t>{1}) << p.DebugString();
    EXPECT_EQ(p.request_id(), 2u);
    EXPECT_EQ(p.tool(), "normals");
    EXPECT_FALSE(p.stage().empty());
    EXPECT_GE(p.fraction(), 0.0);
    EXPECT_LE(p.fraction(), 1.0);
    auto [it, first] = last_fraction.emplace(p.stage(), p.fraction());
    if (!first) {
      EXPECT_GT(p.fraction(), it->second) << p.stage();
      it->second = p.fraction();
    }
    ++progress_seen;
  }
  EXPECT_EQ(delta_versions, (std::vector<std::uint64_t>{1, 2, 3}));
  EXPECT_GE(progress_seen, 1u);
  EXPECT_GE(server.service().stats().progress_events, progress_seen);

  // A replica following the same stream (progress events in between) ends exact.
  auto [state, version] = server.State(session->id());
  ASSERT_EQ(version, 3u);
  ASSERT_TRUE(follower.WaitForVersion(3, kWait)) << follower.status();
  EXPECT_TRUE(follower.status().ok()) << follower.status();
  follower.WithReplica([&](const client::Replica& replica) {
    EXPECT_TRUE(replica.Matches(3));
    EXPECT_TRUE(SamePoints(replica.points(), state));
    EXPECT_TRUE(replica.points().has_normals());
  });
  ExpectContiguous(follower.delta_versions(), 1, 3);
}

}  // namespace
}  // namespace scanclean
