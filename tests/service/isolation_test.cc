// Sessions isolated from each other: a long tool on one session delays no call on another
// (nor reads of its own committed version), and the server's tool time limit cancels a tool
// without touching the session.
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <future>
#include <string>
#include <thread>
#include <vector>

#include "client/lib/session_handle.h"
#include "tests/service/test_server.h"

namespace scanclean {
namespace {

using client::Scope;
using client::SessionHandle;
using client::WatchStream;
using std::chrono::seconds;

// A deadline far below what the long tool takes, far above what an unblocked call takes.
constexpr auto kCallDeadline = seconds(10);

std::chrono::system_clock::time_point Soon() {
  return std::chrono::system_clock::now() + kCallDeadline;
}

// Reads `session`'s Watch stream until a progress event of `tool` arrives.
bool WaitForProgress(v1::ScanClean::Stub* stub, const std::string& session,
                     const std::string& tool) {
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + seconds(60));
  v1::WatchRequest request;
  request.set_session(session);
  auto reader = stub->Watch(&context, request);
  v1::WatchEvent event;
  while (reader->Read(&event)) {
    if (event.has_progress() && event.progress().tool() == tool) {
      context.TryCancel();
      reader->Finish();
      return true;
    }
  }
  return false;
}

// A new Watch stream on `session` delivers its whole snapshot before `deadline`.
bool SnapshotArrives(v1::ScanClean::Stub* stub, const std::string& session,
                     std::uint64_t* version) {
  grpc::ClientContext context;
  context.set_deadline(Soon());
  v1::WatchRequest request;
  request.set_session(session);
  auto reader = stub->Watch(&context, request);
  v1::WatchEvent event;
  bool done = false;
  while (!done && reader->Read(&event)) {
    if (event.has_snapshot_end()) {
      *version = event.snapshot_end().version();
      done = true;
    }
  }
  context.TryCancel();
  reader->Finish();
  return done;
}

// The stall of a `relax iterations=1000`: while it runs on one session, GetSession on it, new
// watchers on it, and GetSession, Apply, CreateSession and a watcher on another session all
// complete well inside their deadlines; then the relax is cancelled and changed nothing.
TEST(IsolationTest, ALongToolDelaysNoOtherSession) {
  testing::TestServer server;  // two tool workers, as on a small machine
  v1::SampleScan busy_sample = testing::Sample(50000, 1);
  v1::SampleScan other_sample = testing::Sample(20000, 2);
  auto busy = SessionHandle::Create(server.channel(), "busy", &busy_sample);
  auto other = SessionHandle::Create(server.channel(), "other", &other_sample);
  ASSERT_TRUE(busy.ok() && other.ok());
  WatchStream other_watcher(server.channel(), other->id());
  ASSERT_TRUE(other_watcher.WaitForVersion(0, testing::kWait)) << other_watcher.status();

  auto stub = server.stub();
  std::atomic<bool> relax_done{false};
  grpc::ClientContext relax_context;
  std::future<grpc::Status> relax = std::async(std::launch::async, [&] {
    v1::ToolRequest request;
    client::FillToolRequest(busy->id(), 1, "relax", {{"iterations", "1000"}}, Scope::All(), "",
                            &request);
    v1::ToolResponse response;
    grpc::Status status = server.stub()->Apply(&relax_context, request, &response);
    relax_done = true;
    return status;
  });
  ASSERT_TRUE(WaitForProgress(stub.get(), busy->id(), "relax"));

  // Reads of the busy session itself: served from its committed version.
  std::vector<std::future<grpc::Status>> gets;
  for (int i = 0; i < 2; ++i) {
    gets.push_back(std::async(std::launch::async, [&] {
      grpc::ClientContext context;
      context.set_deadline(Soon());
      v1::GetSessionRequest request;
      request.set_session(busy->id());
      v1::SessionInfo info;
      return server.stub()->GetSession(&context, request, &info);
    }));
  }
  for (int i = 0; i < 2; ++i) {
    std::uint64_t version = 99;
    EXPECT_TRUE(SnapshotArrives(stub.get(), busy->id(), &version));
    EXPECT_EQ(version, 0u);
  }
  for (auto& get : gets) EXPECT_TRUE(get.get().ok());

  // Calls on the other session.
  {
    grpc::ClientContext context;
    context.set_deadline(Soon());
    v1::GetSessionRequest request;
    request.set_session(other->id());
    v1::SessionInfo info;
    EXPECT_TRUE(stub->GetSession(&context, request, &info).ok());
  }
  Brush brush;
  brush.center = Eigen::Vector3d(0, 0, 1);
  brush.half_extents = Eigen::Vector3d(0.2, 0.2, 0.2);
  {
    grpc::ClientContext context;
    context.set_deadline(Soon());
    v1::ToolRequest request;
    client::FillToolRequest(other->id(), 2, "erase", {}, Scope::InBrush(brush), "", &request);
    v1::ToolResponse response;
    grpc::Status status = stub->Apply(&context, request, &response);
    EXPECT_TRUE(status.ok()) << status.error_message();
    EXPECT_EQ(response.version(), 1u);
  }
  {
    grpc::ClientContext context;
    context.set_deadline(Soon());
    v1::CreateSessionRequest request;
    request.set_name("third");
    *request.mutable_sample() = testing::Sample(5000, 3);
    v1::SessionInfo info;
    EXPECT_TRUE(stub->CreateSession(&context, request, &info).ok());
  }
  EXPECT_TRUE(other_watcher.WaitForVersion(
      1, std::chrono::duration_cast<std::chrono::milliseconds>(kCallDeadline)));
  // All of it happened while the relax was still running.
  EXPECT_FALSE(relax_done.load());

  relax_context.TryCancel();
  EXPECT_EQ(relax.get().error_code(), grpc::StatusCode::CANCELLED);
  auto info = busy->Info();
  ASSERT_TRUE(info.ok());
  EXPECT_EQ(info->version(), 0u);
}

// --max-tool-seconds: the server stops a tool that runs too long with DEADLINE_EXCEEDED naming
// the limit; the session is untouched and takes the next edit.
TEST(IsolationTest, ServerToolTimeLimitCancelsCleanly) {
  service::ServiceOptions options = testing::TestServer::MakeOptions();
  options.max_tool_seconds = 0.5;
  testing::TestServer server(options);
  v1::SampleScan sample = testing::Sample(20000, 4);
  auto session = SessionHandle::Create(server.channel(), "limited", &sample);
  ASSERT_TRUE(session.ok());
  const std::size_t before = server.State(session->id()).first.size();
  auto relax = session->Apply("relax", {{"iterations", "1000"}}, Scope::All());
  ASSERT_FALSE(relax.ok());
  EXPECT_EQ(relax.status().code(), absl::StatusCode::kDeadlineExceeded) << relax.status();
  EXPECT_NE(relax.status().message().find("--max-tool-seconds"), std::string::npos)
      << relax.status();
  auto [points, version] = server.State(session->id());
  EXPECT_EQ(version, 0u);
  EXPECT_EQ(points.size(), before);
  Brush brush;
  brush.center = Eigen::Vector3d(0, 0, 1);
  brush.half_extents = Eigen::Vector3d(0.2, 0.2, 0.2);
  auto erase = session->Apply("erase", {}, Scope::InBrush(brush));
  ASSERT_TRUE(erase.ok()) << erase.status();
  EXPECT_EQ(erase->version, 1u);
}

}  // namespace
}  // namespace scanclean
