// Listen addresses and channel targets: which of them reach only this machine.
#ifndef SCANCLEAN_SERVER_CORE_NET_ADDRESS_H_
#define SCANCLEAN_SERVER_CORE_NET_ADDRESS_H_

#include <string>
#include <string_view>

#include "absl/status/statusor.h"

namespace scanclean {

struct HostPort {
  std::string host;  // without the brackets of an IPv6 literal; empty = every interface
  std::string port;  // digits
};

// Splits "HOST:PORT" or "[IPV6]:PORT". InvalidArgument names what is wrong (no port, a
// non-numeric port, an unclosed bracket, a bare IPv6 literal without brackets).
absl::StatusOr<HostPort> SplitHostPort(std::string_view address);

// True when `address` ("HOST:PORT", "[IPV6]:PORT", "unix:PATH", "unix-abstract:NAME") can
// only be reached from this machine: a local socket, an IPv4 literal in 127.0.0.0/8, the IPv6
// literal ::1 (or ::ffff:127.x.y.z), or the host name "localhost". The host is parsed as an
// address literal (inet_pton), never matched by prefix, and never resolved: every other host
// name (such as "127.0.0.1.nip.io", which public DNS maps to 127.0.0.1) counts as reachable
// from elsewhere, as do "0.0.0.0", "[::]", an empty host and anything unparsable.
bool IsLoopbackAddress(std::string_view address);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_NET_ADDRESS_H_
