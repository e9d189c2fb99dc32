// Small helpers for building absl::Status messages.
#ifndef SCANCLEAN_SERVER_CORE_STATUS_UTIL_H_
#define SCANCLEAN_SERVER_CORE_STATUS_UTIL_H_

#include <string_view>

#include "absl/strings/string_view.h"

namespace scanclean {

// Debian's abseil is built with its own string_view type (ABSL_OPTION_USE_STD_STRING_VIEW 0),
// which does not convert from std::string_view. Wrap std::string_view arguments of
// absl::StrCat and friends with this.
inline absl::string_view AbslView(std::string_view s) {
  return absl::string_view(s.data(), s.size());
}

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_STATUS_UTIL_H_
