// UpdatePresence over a real server on 127.0.0.1: the list relayed to watch streams (the
// brush of each client, joining late, leaving), the rate limit and the errors; and the board's
// timeout on a clock of its own.
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <chrono>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "client/lib/session_handle.h"
#include "proto/wire/wire_codec.h"
#include "server/core/brush.h"
#include "server/service/presence.h"
#include "server/service/scanclean_service.h"
#include "server/session/session_manager.h"

namespace scanclean {
namespace {

using client::SessionHandle;
using client::WatchStream;
using std::chrono::milliseconds;

class TestServer {
 public:
  explicit TestServer(double presence_min_interval_ms = 50.0) {
    auto manager = SessionManager::Open({});
    EXPECT_TRUE(manager.ok()) << manager.status();
    manager_ = std::move(*manager);
    service::ServiceOptions options;
    options.edit_threads = 1;
    options.io_threads = 1;
    options.presence_min_interval_ms = presence_min_interval_ms;
    service_ = std::make_unique<service::ScanCleanService>(manager_.get(), options);
    grpc::ServerBuilder builder;
    builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port_);
    builder.RegisterService(service_.get());
    server_ = builder.BuildAndStart();
    EXPECT_NE(server_, nullptr);
    channel_ = client::Connect("127.0.0.1:" + std::to_string(port_));
  }
  ~TestServer() {
    service_->BeginShutdown();
    server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(5));
    service_->Stop();
  }
  const std::shared_ptr<grpc::Channel>& channel() const { return channel_; }
  service::ScanCleanService& service() { return *service_; }

 private:
  std::unique_ptr<SessionManager> manager_;
  std::unique_ptr<service::ScanCleanService> service_;
  std::unique_ptr<grpc::Server> server_;
  std::shared_ptr<grpc::Channel> channel_;
  int port_ = 0;
};

SessionHandle NewSession(const TestServer& server, const std::string& name) {
  v1::SampleScan sample;
  sample.set_shape(v1::SampleScan::SHAPE_SPHERE);
  sample.set_points(2000);
  sample.set_seed(3);
  absl::StatusOr<SessionHandle> h = SessionHandle::Create(server.channel(), name, &sample);
  EXPECT_TRUE(h.ok()) << h.status();
  return *h;
}

// Until the watch has received `events` presence events (false after 30 s).
bool WaitForPresenceEvents(const WatchStream& watch, std::uint64_t events) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  while (watch.presence_events() < events) {
    if (std::chrono::steady_clock::now() > deadline) return false;
    std::this_thread::sleep_for(milliseconds(2));
  }
  return true;
}

TEST(PresenceServiceTest, WatchersSeeWhoIsThereAndWhereTheirBrushIs) {
  TestServer server;
  SessionHandle alice = NewSession(server, "scan");
  alice.set_client("alice-client");
  WatchStream watch(server.channel(), alice.id());
  ASSERT_TRUE(watch.WaitForVersion(0, milliseconds(30000)));
  EXPECT_EQ(watch.presence_events(), 0u);  // nobody there yet: no event

  Brush brush;
  brush.shape = BrushShape::kEllipsoid;
  brush.center = Eigen::Vector3d(0.1, 0.2, 0.3);
  brush.half_extents = Eigen::Vector3d(0.05, 0.06, 0.07);
  absl::StatusOr<std::uint32_t> n = alice.UpdatePresence("Alice", &brush);
  ASSERT_TRUE(n.ok()) << n.status();
  EXPECT_EQ(*n, 1u);
  ASSERT_TRUE(WaitForPresenceEvents(watch, 1));
  std::vector<v1::ClientPresence> present = watch.presence();
  ASSERT_EQ(present.size(), 1u);
  EXPECT_EQ(present[0].client(), "alice-client");
  EXPECT_EQ(present[0].label(), "Alice");
  ASSERT_TRUE(present[0].has_brush());
  absl::StatusOr<Brush> relayed = wire::FromProto(present[0].brush(), "brush");
  ASSERT_TRUE(relayed.ok()) << relayed.status();
  EXPECT_EQ(relayed->center, brush.center);
  EXPECT_EQ(relayed->half_extents, brush.half_extents);

  // A second client without a brush; a watcher joining now gets the list after its snapshot.
  SessionHandle bob = *SessionHandle::Open(server.channel(), alice.id());
  bob.set_client("bob-client");
  ASSERT_EQ(*bob.UpdatePresence("Bob", nullptr), 2u);
  ASSERT_TRUE(WaitForPresenceEvents(watch, 2));
  WatchStream late(server.channel(), alice.id());
  ASSERT_TRUE(WaitForPresenceEvents(late, 1));
  present = late.presence();
  ASSERT_EQ(present.size(), 2u);
  EXPECT_EQ(present[0].label(), "Alice");  // sorted by client
  EXPECT_EQ(present[1].label(), "Bob");
  EXPECT_FALSE(present[1].has_brush());

  // Leaving: the others drop the client.
  ASSERT_EQ(*alice.UpdatePresence("Alice", nullptr, /*leave=*/true), 1u);
  ASSERT_TRUE(WaitForPresenceEvents(late, 2));
  present = late.presence();
  ASSERT_EQ(present.size(), 1u);
  EXPECT_EQ(present[0].label(), "Bob");
  EXPECT_EQ(server.service().stats().presence_updates, 3u);
  // Presence is no edit: the session's version did not move.
  EXPECT_EQ(alice.Info()->version(), 0u);
}

TEST(PresenceServiceTest, UpdatesAreRateLimitedPerClient) {
  TestServer server(/*presence_min_interval_ms=*/60000.0);  // (the board test times it)
  SessionHandle a = NewSession(server, "scan");
  a.set_client("a");
  ASSERT_TRUE(a.UpdatePresence("A", nullptr).ok());
  const absl::Status again = a.UpdatePresence("A", nullptr).status();
  EXPECT_EQ(again.code(), absl::StatusCode::kResourceExhausted) << again;
  // Another client is not held back by it.
  SessionHandle b = *SessionHandle::Open(server.channel(), a.id());
  b.set_client("b");
  EXPECT_TRUE(b.UpdatePresence("B", nullptr).ok());
  // Leaving always passes, and a client that left may come back at once.
  EXPECT_TRUE(a.UpdatePresence("A", nullptr, /*leave=*/true).ok());
  EXPECT_TRUE(a.UpdatePresence("A", nullptr).ok());
}

TEST(PresenceServiceTest, BadRequestsNameTheirField) {
  TestServer server;
  SessionHandle a = NewSession(server, "scan");
  const absl::Status long_label = a.UpdatePresence(std::string(65, 'x'), nullptr).status();
  EXPECT_EQ(long_label.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(long_label.message().find("label"), std::string::npos) << long_label;
  Brush flat;
  flat.half_extents = Eigen::Vector3d(0.1, 0.0, 0.1);
  const absl::Status bad_brush = a.UpdatePresence("A", &flat).status();
  EXPECT_EQ(bad_brush.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(bad_brush.message().find("brush"), std::string::npos) << bad_brush;
  ASSERT_TRUE(a.Delete().ok());
  EXPECT_EQ(a.UpdatePresence("A", nullptr).status().code(), absl::StatusCode::kNotFound);
}

TEST(PresenceBoardTest, ClientsAreForgottenAfterTheTimeout) {
  using Clock = service::PresenceBoard::Clock;
  service::PresenceBoard board(milliseconds(50), milliseconds(1000));
  const Clock::time_point t0 = Clock::now();
  ASSERT_TRUE(board.Update("s", "a", "A", std::nullopt, false, t0).ok());
  ASSERT_TRUE(board.Update("s", "b", "B", std::nullopt, false, t0 + milliseconds(600)).ok());
  EXPECT_EQ(board.List("s", t0 + milliseconds(900)).clients_size(), 2);
  const v1::PresenceEvent later = board.List("s", t0 + milliseconds(1200));
  ASSERT_EQ(later.clients_size(), 1);  // a's last update is 1.2 s old
  EXPECT_EQ(later.clients(0).client(), "b");
  EXPECT_NEAR(later.clients(0).age_ms(), 600.0, 1e-6);
  EXPECT_EQ(board.List("s", t0 + milliseconds(2000)).clients_size(), 0);
  EXPECT_EQ(board.List("other", t0).clients_size(), 0);
  // The interval counts from the client's own last update.
  ASSERT_TRUE(board.Update("s", "a", "A", std::nullopt, false, t0 + milliseconds(3000)).ok());
  EXPECT_FALSE(board.Update("s", "a", "A", std::nullopt, false, t0 + milliseconds(3049)).ok());
  EXPECT_TRUE(board.Update("s", "a", "A", std::nullopt, false, t0 + milliseconds(3050)).ok());
}

}  // namespace
}  // namespace scanclean
