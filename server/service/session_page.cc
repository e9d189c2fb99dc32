#include "server/service/session_page.h"

#include <algorithm>

#include "absl/status/status.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace scanclean::service {

absl::StatusOr<SessionPage> PageOf(std::span<const SessionSummary> sessions, std::int32_t page_size,
                                   std::string_view page_token) {
  if (page_size < 0) {
    return absl::InvalidArgumentError(absl::StrCat("page_size: ", page_size, " is negative"));
  }
  const std::size_t size = static_cast<std::size_t>(
      page_size == 0 ? kDefaultSessionPage : std::min(page_size, kMaxSessionPage));
  const std::size_t n = sessions.size();
  SessionPage page;
  if (!page_token.empty()) {
    // "<position>.<id>" of the previous page's last session.
    const std::size_t dot = page_token.find('.');
    std::uint64_t position = 0;
    if (dot == std::string_view::npos || dot + 1 == page_token.size() ||
        !absl::SimpleAtoi(absl::string_view(page_token.data(), dot), &position)) {
      return absl::InvalidArgumentError(
          "page_token: not a token of this server (pass next_page_token as it came)");
    }
    const std::string_view last = page_token.substr(dot + 1);
    const auto found = std::find_if(sessions.begin(), sessions.end(),
                                    [&](const SessionSummary& s) { return s.id == last; });
    page.begin = found != sessions.end()
                     ? static_cast<std::size_t>(found - sessions.begin()) + 1
                     : static_cast<std::size_t>(std::min<std::uint64_t>(position, n));
  }
  page.end = std::min(n, page.begin + size);
  if (page.end < n && page.end > page.begin) {
    page.next_token = absl::StrCat(page.end - 1, ".", sessions[page.end - 1].id);
  }
  return page;
}

}  // namespace scanclean::service
