// Pages of ListSessions: which slice of the visible sessions a request asks for, and the token
// of the next page.
#ifndef SCANCLEAN_SERVER_SERVICE_SESSION_PAGE_H_
#define SCANCLEAN_SERVER_SERVICE_SESSION_PAGE_H_

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <string_view>

#include "absl/status/statusor.h"
#include "server/session/session.h"

namespace scanclean::service {

// Sessions per page when the request gives no size, and the most one page holds (a page of
// SessionInfo stays far below gRPC's 4 MiB default message size).
inline constexpr int kDefaultSessionPage = 500;
inline constexpr int kMaxSessionPage = 1000;

struct SessionPage {
  std::size_t begin = 0, end = 0;  // [begin, end) of the listed sessions
  std::string next_token;          // empty on the last page
};

// The page of `sessions` (in listing order) that `page_size` and `page_token` ask for. The
// token names the last session of the previous page and its position: the next page starts
// after that session, or at its old position when it has been deleted since. INVALID_ARGUMENT
// for a negative size or a token this function did not make.
absl::StatusOr<SessionPage> PageOf(std::span<const SessionSummary> sessions, std::int32_t page_size,
                                   std::string_view page_token);

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_SESSION_PAGE_H_
