#include "server/core/net_address.h"

#include <arpa/inet.h>
#include <netinet/in.h>

#include <algorithm>
#include <cstring>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"

namespace scanclean {

absl::StatusOr<HostPort> SplitHostPort(std::string_view address) {
  HostPort out;
  std::string_view rest;
  if (!address.empty() && address.front() == '[') {
    const std::size_t close = address.find(']');
    if (close == std::string_view::npos) {
      return absl::InvalidArgumentError(
          absl::StrCat("address '", AbslView(address), "': '[' without ']'"));
    }
    out.host = std::string(address.substr(1, close - 1));
    rest = address.substr(close + 1);
    if (rest.empty() || rest.front() != ':') {
      return absl::InvalidArgumentError(
          absl::StrCat("address '", AbslView(address), "': no ':PORT' after ']'"));
    }
    rest.remove_prefix(1);
  } else {
    const std::size_t colon = address.rfind(':');
    if (colon == std::string_view::npos) {
      return absl::InvalidArgumentError(
          absl::StrCat("address '", AbslView(address), "': no ':PORT'"));
    }
    out.host = std::string(address.substr(0, colon));
    if (out.host.find(':') != std::string::npos) {
      return absl::InvalidArgumentError(absl::StrCat(
          "address '", AbslView(address), "': write an IPv6 address in brackets, [ADDR]:PORT"));
    }
    rest = address.substr(colon + 1);
  }
  if (rest.empty() || rest.size() > 5 ||
      !std::all_of(rest.begin(), rest.end(), [](char c) { return c >= '0' && c <= '9'; })) {
    return absl::InvalidArgumentError(
        absl::StrCat("address '", AbslView(address), "': the port must be a number"));
  }
  out.port = std::string(rest);
  return out;
}

bool IsLoopbackAddress(std::string_view address) {
  if (address.starts_with("unix:") || address.starts_with("unix-abstract:")) return true;
  absl::StatusOr<HostPort> split = SplitHostPort(address);
  if (!split.ok()) return false;
  const std::string& host = split->host;
  if (absl::AsciiStrToLower(host) == "localhost") return true;
  in_addr v4{};
  if (inet_pton(AF_INET, host.c_str(), &v4) == 1) {
    return (ntohl(v4.s_addr) >> 24) == 127;
  }
  in6_addr v6{};
  if (inet_pton(AF_INET6, host.c_str(), &v6) == 1) {
    if (IN6_IS_ADDR_LOOPBACK(&v6)) return true;
    if (IN6_IS_ADDR_V4MAPPED(&v6)) return v6.s6_addr[12] == 127;
    return false;
  }
  return false;  // a host name other than localhost, or nothing parsable
}

}  // namespace scanclean
