// Retries and deletion against a real server on 127.0.0.1:0 with real stubs: a request
// retried with the same request_id and client is answered again, not applied again (Apply,
// Edit, Undo, Redo); a deleted session ends its watch streams and its Edit streams' bindings.
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

#include "client/lib/session_handle.h"
#include "server/core/brush.h"
#include "tests/service/test_server.h"

namespace scanclean {
namespace {

using client::Scope;
using client::SessionHandle;
using testing::Sample;
using testing::TestServer;

constexpr auto kDeadline = std::chrono::seconds(20);

// A box of half size 0.3 on the unit sphere of the sample, at `z` = +-1.
Brush Cap(double z) {
  Brush b;
  b.center = Eigen::Vector3d(0, 0, z);
  b.half_extents = Eigen::Vector3d(0.3, 0.3, 0.3);
  return b;
}

v1::ToolRequest EraseRequest(const std::string& session, std::uint64_t request_id,
                             const Brush& brush, const std::string& client) {
  v1::ToolRequest request;
  client::FillToolRequest(session, request_id, "erase", {}, Scope::InBrush(brush), client,
                          &request);
  return request;
}

void SetDeadline(grpc::ClientContext* context) {
  context->set_deadline(std::chrono::system_clock::now() + kDeadline);
}

grpc::Status Apply(v1::ScanClean::Stub& stub, const v1::ToolRequest& request,
                   v1::ToolResponse* response) {
  grpc::ClientContext context;
  SetDeadline(&context);
  return stub.Apply(&context, request, response);
}

grpc::Status UndoRedo(v1::ScanClean::Stub& stub, const std::string& session, std::uint64_t id,
                      const std::string& client, bool redo, v1::ToolResponse* response) {
  v1::UndoRequest request;
  request.set_session(session);
  request.set_client(client);
  request.set_request_id(id);
  grpc::ClientContext context;
  SetDeadline(&context);
  return redo ? stub.Redo(&context, request, response) : stub.Undo(&context, request, response);
}

v1::SessionInfo Info(v1::ScanClean::Stub& stub, const std::string& session) {
  v1::GetSessionRequest request;
  request.set_session(session);
  v1::SessionInfo info;
  grpc::ClientContext context;
  SetDeadline(&context);
  EXPECT_TRUE(stub.GetSession(&context, request, &info).ok());
  return info;
}

// Writes `requests` on one Edit stream and returns the answers.
std::vector<v1::ToolResponse> EditOnce(v1::ScanClean::Stub& stub,
                                       const std::vector<v1::ToolRequest>& requests) {
  grpc::ClientContext context;
  SetDeadline(&context);
  auto stream = stub.Edit(&context);
  for (const v1::ToolRequest& r : requests) EXPECT_TRUE(stream->Write(r));
  stream->WritesDone();
  std::vector<v1::ToolResponse> responses;
  v1::ToolResponse response;
  while (stream->Read(&response)) responses.push_back(response);
  EXPECT_TRUE(stream->Finish().ok());
  return responses;
}

class RetryTest : public ::testing::Test {
 protected:
  void SetUp() override {
    v1::SampleScan sample = Sample(5000, 7);
    auto session = SessionHandle::Create(server_.channel(), "retries", &sample);
    ASSERT_TRUE(session.ok()) << session.status();
    id_ = session->id();
    points_ = session->Info()->point_count();
  }

  TestServer server_;
  std::unique_ptr<v1::ScanClean::Stub> stub_ = server_.stub();
  std::string id_;
  std::uint64_t points_ = 0;
};

// The answer of an Apply is lost; the client retries after its edit was undone (by itself or
// by someone else): the retry is answered with the first answer, and erases nothing again.
TEST_F(RetryTest, RetriedApplyIsAnsweredAgainNotAppliedAgain) {
  const v1::ToolRequest erase = EraseRequest(id_, 11, Cap(1), "alice");
  v1::ToolResponse first;
  ASSERT_TRUE(Apply(*stub_, erase, &first).ok());
  ASSERT_EQ(first.version(), 1u);
  ASSERT_GT(first.removed(), 0u);
  EXPECT_FALSE(first.replayed());
  v1::ToolResponse undone;
  ASSERT_TRUE(UndoRedo(*stub_, id_, 12, "alice", false, &undone).ok());
  ASSERT_EQ(undone.version(), 2u);

  v1::ToolResponse again;
  ASSERT_TRUE(Apply(*stub_, erase, &again).ok());
  EXPECT_TRUE(again.replayed());
  EXPECT_EQ(again.request_id(), 11u);
  EXPECT_EQ(again.version(), first.version());
  EXPECT_EQ(again.removed(), first.removed());
  EXPECT_EQ(again.point_count(), first.point_count());
  const v1::SessionInfo info = Info(*stub_, id_);
  EXPECT_EQ(info.version(), 2u);
  EXPECT_EQ(info.point_count(), points_);
}

// A retried Undo whose answer was lost must not undo twice; the same for Redo.
TEST_F(RetryTest, RetriedUndoAndRedoUndoAndRedoOnce) {
  v1::ToolResponse r;
  ASSERT_TRUE(Apply(*stub_, EraseRequest(id_, 1, Cap(1), "bob"), &r).ok());
  const std::uint64_t after_first = r.point_count();
  ASSERT_TRUE(Apply(*stub_, EraseRequest(id_, 2, Cap(-1), "bob"), &r).ok());
  ASSERT_EQ(r.version(), 2u);

  v1::ToolResponse undo, undo_again;
  ASSERT_TRUE(UndoRedo(*stub_, id_, 3, "bob", false, &undo).ok());
  ASSERT_TRUE(UndoRedo(*stub_, id_, 3, "bob", false, &undo_again).ok());
  EXPECT_EQ(undo.version(), 3u);
  EXPECT_FALSE(undo.replayed());
  EXPECT_TRUE(undo_again.replayed());
  EXPECT_EQ(undo_again.version(), 3u);
  EXPECT_EQ(undo_again.request_id(), 3u);
  v1::SessionInfo info = Info(*stub_, id_);
  EXPECT_EQ(info.version(), 3u);
  EXPECT_EQ(info.point_count(), after_first);  // only the second erase undone
  EXPECT_EQ(info.undo_depth(), 1u);

  v1::ToolResponse redo, redo_again;
  ASSERT_TRUE(UndoRedo(*stub_, id_, 4, "bob", true, &redo).ok());
  ASSERT_TRUE(UndoRedo(*stub_, id_, 4, "bob", true, &redo_again).ok());
  EXPECT_TRUE(redo_again.replayed());
  EXPECT_EQ(redo_again.version(), redo.version());
  info = Info(*stub_, id_);
  EXPECT_EQ(info.version(), 4u);
  EXPECT_EQ(info.undo_depth(), 2u);
}

// An Edit stream broke before its answers came; the client sends the same requests on a new
// stream: the committed one is answered again, the new one runs. Apply sees the same window.
TEST_F(RetryTest, RetriedEditRequestsOnANewStreamAreAnsweredAgain) {
  const v1::ToolRequest a = EraseRequest(id_, 31, Cap(1), "carol");
  const std::vector<v1::ToolResponse> first = EditOnce(*stub_, {a});
  ASSERT_EQ(first.size(), 1u);
  ASSERT_EQ(first[0].error_code(), 0) << first[0].error_message();
  ASSERT_EQ(first[0].version(), 1u);
  v1::ToolResponse undone;
  ASSERT_TRUE(UndoRedo(*stub_, id_, 32, "carol", false, &undone).ok());

  const v1::ToolRequest b = EraseRequest(id_, 33, Cap(-1), "carol");
  const std::vector<v1::ToolResponse> second = EditOnce(*stub_, {a, b});
  ASSERT_EQ(second.size(), 2u);
  EXPECT_EQ(second[0].error_code(), 0);
  EXPECT_TRUE(second[0].replayed());
  EXPECT_EQ(second[0].version(), 1u);
  EXPECT_EQ(second[0].removed(), first[0].removed());
  EXPECT_EQ(second[1].error_code(), 0) << second[1].error_message();
  EXPECT_FALSE(second[1].replayed());
  EXPECT_EQ(second[1].version(), 3u);  // erase, undo, then b; a not again

  v1::ToolResponse via_apply;
  ASSERT_TRUE(Apply(*stub_, b, &via_apply).ok());
  EXPECT_TRUE(via_apply.replayed());
  EXPECT_EQ(Info(*stub_, id_).version(), 3u);
}

// A reused id for another request is refused, naming the field; nothing changes.
TEST_F(RetryTest, AReusedIdForADifferentRequestIsRefused) {
  v1::ToolResponse r;
  ASSERT_TRUE(Apply(*stub_, EraseRequest(id_, 41, Cap(1), "dave"), &r).ok());
  const grpc::Status other = Apply(*stub_, EraseRequest(id_, 41, Cap(-1), "dave"), &r);
  EXPECT_EQ(other.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(other.error_message().find("request_id: 41"), std::string::npos)
      << other.error_message();
  const grpc::Status undo = UndoRedo(*stub_, id_, 41, "dave", false, &r);
  EXPECT_EQ(undo.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  const std::vector<v1::ToolResponse> streamed =
      EditOnce(*stub_, {EraseRequest(id_, 41, Cap(-1), "dave")});
  ASSERT_EQ(streamed.size(), 1u);
  EXPECT_EQ(streamed[0].error_code(), static_cast<int>(grpc::StatusCode::INVALID_ARGUMENT));
  EXPECT_EQ(Info(*stub_, id_).version(), 1u);
}

// Ids are per client; request_id 0 is never de-duplicated; the window keeps the last N.
TEST(RetryWindowTest, IdsArePerClientZeroIsNeverKeptAndTheWindowIsBounded) {
  service::ServiceOptions options = TestServer::MakeOptions();
  options.request_window_per_client = 2;
  TestServer server(options);
  v1::SampleScan sample = Sample(5000, 8);
  auto session = SessionHandle::Create(server.channel(), "window", &sample);
  ASSERT_TRUE(session.ok()) << session.status();
  auto stub = server.stub();
  const std::string id = session->id();
  v1::ToolResponse r;
  // Two erases, by two clients under the same id: both applied.
  ASSERT_TRUE(Apply(*stub, EraseRequest(id, 5, Cap(1), "erin"), &r).ok());
  ASSERT_TRUE(Apply(*stub, EraseRequest(id, 5, Cap(-1), "frank"), &r).ok());
  EXPECT_FALSE(r.replayed());
  EXPECT_EQ(r.version(), 2u);
  // Undo with id 0, twice: undoes twice.
  ASSERT_TRUE(UndoRedo(*stub, id, 0, "erin", false, &r).ok());
  ASSERT_TRUE(UndoRedo(*stub, id, 0, "erin", false, &r).ok());
  EXPECT_FALSE(r.replayed());
  EXPECT_EQ(r.version(), 4u);
  // erin's ids 5, 6, 7: the window of 2 keeps 6 and 7.
  ASSERT_TRUE(UndoRedo(*stub, id, 6, "erin", true, &r).ok());
  ASSERT_TRUE(UndoRedo(*stub, id, 7, "erin", true, &r).ok());
  EXPECT_EQ(r.version(), 6u);
  ASSERT_TRUE(UndoRedo(*stub, id, 7, "erin", true, &r).ok());
  EXPECT_TRUE(r.replayed());
  ASSERT_TRUE(Apply(*stub, EraseRequest(id, 5, Cap(1), "erin"), &r).ok());
  EXPECT_FALSE(r.replayed());  // forgotten: run again (nothing left to erase in that cap)
  EXPECT_EQ(Info(*stub, id).version(), 6u);
}

// A watch stream of a deleted session ends with NOT_FOUND naming the deletion.
TEST(DeleteSessionTest, EndsItsWatchStreams) {
  TestServer server;
  v1::SampleScan sample = Sample(2000, 9);
  auto session = SessionHandle::Create(server.channel(), "doomed", &sample);
  ASSERT_TRUE(session.ok()) << session.status();
  auto stub = server.stub();
  grpc::ClientContext context;
  SetDeadline(&context);
  v1::WatchRequest request;
  request.set_session(session->id());
  auto reader = stub->Watch(&context, request);
  v1::WatchEvent event;
  bool snapshot_done = false;
  while (!snapshot_done && reader->Read(&event)) snapshot_done = event.has_snapshot_end();
  ASSERT_TRUE(snapshot_done);
  ASSERT_TRUE(session->Delete().ok());
  while (reader->Read(&event)) {
  }
  const grpc::Status status = reader->Finish();
  EXPECT_EQ(status.error_code(), grpc::StatusCode::NOT_FOUND) << status.error_message();
  EXPECT_NE(status.error_message().find("was deleted"), std::string::npos)
      << status.error_message();
  EXPECT_NE(status.error_message().find(session->id()), std::string::npos);
}

// An Edit stream that used a deleted session: its next request for it is NOT_FOUND naming the
// deletion, and a new session under the same name is found afresh.
TEST(DeleteSessionTest, UnbindsItsEditStreams) {
  TestServer server;
  v1::SampleScan sample = Sample(2000, 10);
  auto session = SessionHandle::Create(server.channel(), "doomed", &sample);
  ASSERT_TRUE(session.ok()) << session.status();
  const std::string old_id = session->id();
  auto stub = server.stub();
  grpc::ClientContext context;
  SetDeadline(&context);
  auto stream = stub->Edit(&context);
  v1::ToolResponse response;
  ASSERT_TRUE(stream->Write(EraseRequest("doomed", 1, Cap(1), "gina")));
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_EQ(response.error_code(), 0) << response.error_message();

  ASSERT_TRUE(session->Delete().ok());
  ASSERT_TRUE(stream->Write(EraseRequest("doomed", 2, Cap(-1), "gina")));
  ASSERT_TRUE(stream->Read(&response));
  EXPECT_EQ(response.error_code(), static_cast<int>(grpc::StatusCode::NOT_FOUND));
  EXPECT_NE(response.error_message().find("was deleted"), std::string::npos)
      << response.error_message();
  EXPECT_NE(response.error_message().find(old_id), std::string::npos);

  auto reborn = SessionHandle::Create(server.channel(), "doomed", &sample);
  ASSERT_TRUE(reborn.ok()) << reborn.status();
  ASSERT_TRUE(stream->Write(EraseRequest("doomed", 3, Cap(-1), "gina")));
  ASSERT_TRUE(stream->Read(&response));
  EXPECT_EQ(response.error_code(), 0) << response.error_message();
  EXPECT_EQ(response.version(), 1u);
  EXPECT_EQ(reborn->Info()->version(), 1u);
  stream->WritesDone();
  EXPECT_TRUE(stream->Finish().ok());
}

}  // namespace
}  // namespace scanclean
