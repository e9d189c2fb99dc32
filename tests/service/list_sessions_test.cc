// ListSessions in pages: over the wire (every session once, in creation order, however many),
// and the page arithmetic of server/service/session_page.h.
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <set>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/service/session_page.h"
#include "tests/service/test_server.h"

namespace scanclean {
namespace {

using testing::TestServer;

std::vector<SessionSummary> Summaries(int n) {
  std::vector<SessionSummary> out(n);
  for (int i = 0; i < n; ++i) out[i].id = absl::StrCat("s-", i);
  return out;
}

// All pages of `page_size` over the wire: the ids in order; fails the test on an error.
std::vector<std::string> AllPages(v1::ScanClean::Stub& stub, int page_size, int* pages) {
  std::vector<std::string> ids;
  v1::ListSessionsRequest request;
  request.set_page_size(page_size);
  *pages = 0;
  do {
    v1::ListSessionsResponse response;
    grpc::ClientContext context;
    const grpc::Status status = stub.ListSessions(&context, request, &response);
    EXPECT_TRUE(status.ok()) << status.error_message();
    if (!status.ok()) break;
    ++*pages;
    for (const v1::SessionInfo& s : response.sessions()) ids.push_back(s.id());
    request.set_page_token(response.next_page_token());
  } while (!request.page_token().empty());
  return ids;
}

// 12,000 sessions with 250-character names are about 4.5 MB of SessionInfo: one answer would
// pass gRPC's default 4 MiB limit. Paged, the client gets every session once, in creation
// order.
TEST(ListSessionsTest, ManySessionsComeInPagesEachOnceInCreationOrder) {
  TestServer server;
  std::vector<std::string> created;
  for (int i = 0; i < 12000; ++i) {
    auto session = server.manager().Create(absl::StrCat(i, "-", std::string(240, 'n')), PointSet());
    ASSERT_TRUE(session.ok()) << session.status();
    created.push_back((*session)->id());
  }
  auto stub = server.stub();
  int pages = 0;
  EXPECT_EQ(AllPages(*stub, 0, &pages), created);
  EXPECT_EQ(pages, 24);  // the default page of 500
  EXPECT_EQ(AllPages(*stub, 5000, &pages), created);
  EXPECT_EQ(pages, 12);  // at most 1000 per page
}

// The next page starts after the previous page's last session, wherever it has moved; only
// when that session itself is deleted does the page start at its old position.
TEST(ListSessionsTest, DeletionsBetweenPages) {
  TestServer server;
  std::vector<std::string> created;
  for (int i = 0; i < 12; ++i) {
    auto session = server.manager().Create(absl::StrCat("s", i), PointSet());
    ASSERT_TRUE(session.ok());
    created.push_back((*session)->id());
  }
  auto stub = server.stub();
  auto page = [&](const std::string& token, v1::ListSessionsResponse* response) {
    v1::ListSessionsRequest request;
    request.set_page_size(4);
    request.set_page_token(token);
    grpc::ClientContext context;
    const grpc::Status status = stub->ListSessions(&context, request, response);
    EXPECT_TRUE(status.ok()) << status.error_message();
  };
  v1::ListSessionsResponse first, second, third;
  page("", &first);
  ASSERT_EQ(first.sessions_size(), 4);
  // A session before the anchor goes: the next page still starts right after the anchor.
  ASSERT_TRUE(server.manager().Delete(created[1]).ok());
  page(first.next_page_token(), &second);
  ASSERT_EQ(second.sessions_size(), 4);
  EXPECT_EQ(second.sessions(0).id(), created[4]);
  EXPECT_EQ(second.sessions(3).id(), created[7]);
  // The anchor itself goes: the page starts at the anchor's old position (created[8] moved
  // down by one, to where created[7] was, and comes first).
  ASSERT_TRUE(server.manager().Delete(created[7]).ok());
  page(second.next_page_token(), &third);
  ASSERT_EQ(third.sessions_size(), 4);
  EXPECT_EQ(third.sessions(0).id(), created[8]);
  EXPECT_EQ(third.sessions(3).id(), created[11]);
  EXPECT_TRUE(third.next_page_token().empty());
}

TEST(ListSessionsTest, NegativeSizeAndForeignTokensAreInvalidArguments) {
  TestServer server;
  ASSERT_TRUE(server.manager().Create("one", PointSet()).ok());
  auto stub = server.stub();
  for (const auto& [size, token] : std::vector<std::pair<int, std::string>>{
           {-1, ""}, {0, "garbage"}, {0, "12"}, {0, "x.s-1"}, {0, "3."}}) {
    v1::ListSessionsRequest request;
    request.set_page_size(size);
    request.set_page_token(token);
    v1::ListSessionsResponse response;
    grpc::ClientContext context;
    const grpc::Status status = stub->ListSessions(&context, request, &response);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << size << " " << token;
    EXPECT_NE(status.error_message().find(size < 0 ? "page_size" : "page_token"), std::string::npos)
        << status.error_message();
  }
}

TEST(SessionPageTest, SlicesAndTokens) {
  const std::vector<SessionSummary> sessions = Summaries(7);
  auto page = service::PageOf(sessions, 3, "");
  ASSERT_TRUE(page.ok());
  EXPECT_EQ(page->begin, 0u);
  EXPECT_EQ(page->end, 3u);
  EXPECT_EQ(page->next_token, "2.s-2");
  page = service::PageOf(sessions, 3, page->next_token);
  ASSERT_TRUE(page.ok());
  EXPECT_EQ(page->begin, 3u);
  EXPECT_EQ(page->end, 6u);
  page = service::PageOf(sessions, 3, page->next_token);
  ASSERT_TRUE(page.ok());
  EXPECT_EQ(page->begin, 6u);
  EXPECT_EQ(page->end, 7u);
  EXPECT_TRUE(page->next_token.empty());
  // An exact fit ends without a token; an empty list is one empty page.
  page = service::PageOf(Summaries(6), 3, "2.s-2");
  ASSERT_TRUE(page.ok());
  EXPECT_TRUE(page->next_token.empty());
  page = service::PageOf({}, 0, "");
  ASSERT_TRUE(page.ok());
  EXPECT_EQ(page->end, 0u);
  EXPECT_TRUE(page->next_token.empty());
  // A vanished anchor: the position it had, clamped to the list.
  page = service::PageOf(sessions, 3, "4.s-gone");
  ASSERT_TRUE(page.ok());
  EXPECT_EQ(page->begin, 4u);
  page = service::PageOf(sessions, 3, "99.s-gone");
  ASSERT_TRUE(page.ok());
  EXPECT_EQ(page->begin, 7u);
  EXPECT_EQ(page->end, 7u);
}

}  // namespace
}  // namespace scanclean
