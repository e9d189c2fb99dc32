// Who is calling and what they may do: bearer tokens and client certificates mapped to an
// identity, a role and the sessions the role reaches (docs/security.md).
#ifndef SCANCLEAN_SERVER_SERVICE_AUTH_H_
#define SCANCLEAN_SERVER_SERVICE_AUTH_H_

#include <grpcpp/grpcpp.h>

#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace scanclean::service {

// Each role has the rights of the ones before it.
enum class Role : int {
  kViewer = 1,  // list, get, watch, download, classify, list tools
  kEditor = 2,  // + tools (Apply, Edit), select, undo, redo, create and upload sessions
  kAdmin = 3,   // + delete; every session whatever the pattern
};
std::string_view RoleName(Role role);

// One line of the tokens file: `TOKEN ROLE IDENTITY [SESSION-PATTERN]`. TOKEN `cert` makes it a
// rule for a verified client certificate whose identity is IDENTITY instead of a bearer token.
struct TokenEntry {
  std::string token;  // empty for a certificate rule
  Role role = Role::kViewer;
  std::string identity;
  std::string session_pattern = "*";  // glob over session names; "*" = every session
  int line = 0;                       // in the file, for messages
};

inline constexpr std::size_t kMinTokenLength = 16;
inline constexpr std::size_t kMaxTokenLength = 512;
inline constexpr std::size_t kMaxIdentityLength = 64;
inline constexpr std::size_t kMaxClientLabelLength = 64;

// The parsed tokens file. Immutable; a reload builds a new one.
class TokenTable {
 public:
  // Parses the file's text. Blank lines and lines whose first non-blank character is `#` are
  // skipped; a field starting with `#` ends the line. InvalidArgument names the line and the
  // field that is wrong (never a token's value): a token shorter than kMinTokenLength or with
  // characters outside [A-Za-z0-9._~+/=-], an unknown role, an identity outside
  // [A-Za-z0-9._@-] or longer than kMaxIdentityLength, a pattern on an admin line, a token or a
  // certificate identity given twice, too many fields, or no entry at all.
  static absl::StatusOr<TokenTable> Parse(std::string_view text);
  // Reads and parses `path`; the message starts with the path.
  static absl::StatusOr<TokenTable> Load(const std::string& path);

  // The entry of a bearer token (compared in constant time against every entry), or null.
  const TokenEntry* FindToken(std::string_view token) const;
  // The certificate rule matching one of a verified certificate's identities, or null.
  const TokenEntry* FindCertificate(std::span<const std::string> identities) const;

  std::size_t tokens() const;
  std::size_t certificate_rules() const;
  const std::vector<TokenEntry>& entries() const { return entries_; }

 private:
  std::vector<TokenEntry> entries_;
};

// The authenticated caller of one call.
struct Caller {
  // False when the server runs without a tokens file: the caller is then an admin and names
  // itself in `client` fields (loopback development, tests).
  bool authenticated = false;
  std::string identity;  // from the token or the certificate; empty when not authenticated
  Role role = Role::kAdmin;
  std::string session_pattern = "*";
  std::string peer;  // the transport peer ("ipv4:127.0.0.1:5555")

  // Whether the caller's sessions include the session called `name`.
  bool CanSee(std::string_view name) const;
  // Whether they include every session (an admin, or the pattern "*").
  bool SeesEverySession() const { return role == Role::kAdmin || session_pattern == "*"; }
  // PermissionDenied unless the role includes `needed`.
  absl::Status Require(Role needed) const;
  // The client (selection owner, journal and presence name) a request acts as. Not
  // authenticated: `requested`, else the peer. Authenticated: empty or the identity itself is
  // the identity; "IDENTITY/LABEL" is that sub-client; a bare LABEL (no '/') is short for
  // "IDENTITY/LABEL". Labels are 1..kMaxClientLabelLength of [A-Za-z0-9._-]
  // (InvalidArgument otherwise); naming another identity is PermissionDenied.
  absl::StatusOr<std::string> ClientFor(std::string_view requested) const;
  // "alice (editor)" or the peer, for log lines.
  std::string LogName() const;
};

// The refusal sent for a missing, malformed or unknown credential: one message for all, so
// that it tells nothing about which tokens exist.
absl::Status Unauthenticated();
// The refusal for a session the caller's pattern does not reach: exactly what an unknown
// session answers.
absl::Status SessionNotVisible(std::string_view id_or_name);

// Authenticates calls against the current TokenTable. Without a table (no tokens file)
// every call is an unauthenticated admin. Thread-safe; Replace swaps the table for calls
// that start afterwards.
class Authenticator {
 public:
  explicit Authenticator(std::shared_ptr<const TokenTable> table);

  bool enabled() const { return enabled_; }
  void Replace(std::shared_ptr<const TokenTable> table);
  // Bumped by every Replace (streams re-check their caller when it moved).
  std::uint64_t generation() const;

  // The caller of a call: the bearer token of the `authorization` metadata ("Bearer T"), else
  // a verified client certificate with a rule, else Unauthenticated. A token that is present
  // but unknown is refused even when a certificate would match.
  absl::StatusOr<Caller> Authenticate(const grpc::ServerContextBase& context) const;

 private:
  const bool enabled_;
  mutable std::mutex mu_;
  std::shared_ptr<const TokenTable> table_;
  std::uint64_t generation_ = 0;
};

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_AUTH_H_
