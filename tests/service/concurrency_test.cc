// Many clients on one session at once: 16 editors (Edit streams and unary calls, undo and
// redo among them) and 16 watchers, half of them joining late and one stalled, must all end
// holding exactly the session's points, with deltas in version order and no gaps.
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <atomic>
#include <memory>
#include <random>
#include <set>
#include <thread>
#include <vector>

#include "client/lib/replica.h"
#include "client/lib/session_handle.h"
#include "tests/service/test_server.h"

namespace scanclean {
namespace {

using client::Scope;
using client::SessionHandle;
using client::WatchStream;

constexpr int kEditors = 16;
constexpr int kWatchers = 16;
constexpr int kEditsPerEditor = 24;

// A box brush around a random point of the unit sphere.
Brush RandomBrush(std::mt19937_64& rng) {
  std::normal_distribution<double> g(0.0, 1.0);
  Eigen::Vector3d d(g(rng), g(rng), g(rng));
  Brush b;
  b.shape = BrushShape::kBox;
  b.center = d.normalized();
  b.half_extents = Eigen::Vector3d::Constant(0.06);
  return b;
}

// Editor `e`: even editors pipeline erases on an Edit stream, odd ones call Apply, Undo and
// Redo one at a time. Returns the versions the server acknowledged.
std::vector<std::uint64_t> RunEditor(const testing::TestServer& server, const std::string& id,
                                     int e) {
  std::vector<std::uint64_t> versions;
  std::mt19937_64 rng(100 + e);
  auto channel = server.NewConnection();
  const std::string client = "editor-" + std::to_string(e);
  if (e % 2 == 0) {
    auto stub = v1::ScanClean::NewStub(channel);
    grpc::ClientContext context;
    auto stream = stub->Edit(&context);
    for (int i = 0; i < kEditsPerEditor; ++i) {
      v1::ToolRequest request;
      client::FillToolRequest(id, i, "erase", {}, Scope::InBrush(RandomBrush(rng)), client,
                              &request);
      if (!stream->Write(request)) break;
    }
    stream->WritesDone();
    v1::ToolResponse response;
    while (stream->Read(&response)) {
      EXPECT_EQ(response.error_code(), 0) << response.error_message();
      versions.push_back(response.version());
    }
    EXPECT_TRUE(stream->Finish().ok());
    return versions;
  }
  absl::StatusOr<SessionHandle> session = SessionHandle::Open(channel, id);
  EXPECT_TRUE(session.ok()) << session.status();
  if (!session.ok()) return versions;
  session->set_client(client);
  for (int i = 0; i < kEditsPerEditor; ++i) {
    const int kind = static_cast<int>(rng() % 4);
    absl::StatusOr<client::ToolResult> result =
        kind == 2   ? session->Undo()
        : kind == 3 ? session->Redo()
                    : session->Apply("erase", {}, Scope::InBrush(RandomBrush(rng)));
    if (result.ok()) {
      versions.push_back(result->version);
    } else {
      // Nothing to undo or redo (another editor got there first) is an answer too.
      EXPECT_EQ(result.status().code(), absl::StatusCode::kFailedPrecondition) << result.status();
    }
  }
  return versions;
}

TEST(ConcurrencyTest, SixteenEditorsAndSixteenWatchersConverge) {
  service::ServiceOptions options = testing::TestServer::MakeOptions();
  options.watch_queue_max_deltas = 32;  // the stalled watcher falls behind quickly
  testing::TestServer server(options);
  v1::SampleScan sample = testing::Sample(30000, 21);
  auto session = SessionHandle::Create(server.channel(), "crowd", &sample);
  ASSERT_TRUE(session.ok()) << session.status();
  const std::string id = session->id();

  // Half the watchers from the start (one of them stalled), half joining while edits run.
  std::vector<std::unique_ptr<WatchStream>> watchers;
  for (int w = 0; w < kWatchers / 2; ++w) {
    watchers.push_back(std::make_unique<WatchStream>(server.NewConnection(), id));
    ASSERT_TRUE(watchers.back()->WaitForVersion(0, testing::kWait)) << watchers.back()->status();
  }
  WatchStream& stalled = *watchers[0];
  stalled.Pause();

  std::vector<std::vector<std::uint64_t>> acknowledged(kEditors);
  std::vector<std::thread> editors;
  for (int e = 0; e < kEditors; ++e) {
    editors.emplace_back([&, e] { acknowledged[e] = RunEditor(server, id, e); });
  }
  for (int w = kWatchers / 2; w < kWatchers; ++w) {
    watchers.push_back(std::make_unique<WatchStream>(server.NewConnection(), id));
  }
  for (std::thread& t : editors) t.join();
  stalled.Resume();

  auto [state, version] = server.State(id);
  std::set<std::uint64_t> seen;
  for (const auto& versions : acknowledged) seen.insert(versions.begin(), versions.end());
  ASSERT_GT(version, static_cast<std::uint64_t>(kEditors * kEditsPerEditor / 2));
  EXPECT_EQ(*seen.rbegin(), version);
  for (std::size_t w = 0; w < watchers.size(); ++w) {
    WatchStream& watcher = *watchers[w];
    ASSERT_TRUE(watcher.WaitForVersion(version, testing::kWait)) << w << ": " << watcher.status();
    EXPECT_TRUE(watcher.status().ok()) << w << ": " << watcher.status();
    std::size_t resyncs = 0;
    watcher.WithReplica([&](const client::Replica& replica) {
      EXPECT_TRUE(replica.Matches(version)) << w;
      EXPECT_TRUE(SamePoints(replica.points(), state)) << w;
      resyncs = replica.resyncs();
      if (w == 0) {
        EXPECT_GE(replica.resyncs(), 1u);
      }
    });
    // Deltas strictly one version apart, from the watcher's snapshot on. A watcher resynced
    // (the stalled one; on a loaded machine any that fell past the queue bound) restarts from
    // a fresh snapshot, so its deltas skip the versions the snapshot covers.
    const std::vector<std::uint64_t> deltas = watcher.delta_versions();
    for (std::size_t i = 1; i < deltas.size() && resyncs == 0; ++i) {
      EXPECT_EQ(deltas[i], deltas[i - 1] + 1) << "watcher " << w << " delta " << i;
    }
  }
  EXPECT_GE(server.service().stats().resyncs, 1u);
}

}  // namespace
}  // namespace scanclean
