#include "server/service/auth.h"

#include <fnmatch.h>

#include <algorithm>
#include <fstream>
#include <iterator>
#include <set>
#include <sstream>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"

namespace scanclean::service {

namespace {

bool IsTokenChar(char c) {
  return absl::ascii_isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '~' ||
         c == '+' || c == '/' || c == '=' || c == '-';
}

bool IsIdentityChar(char c) {
  return absl::ascii_isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '@' ||
         c == '-';
}

bool IsLabelChar(char c) {
  return absl::ascii_isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-';
}

template <typename Pred>
bool AllOf(std::string_view s, Pred pred) {
  return std::all_of(s.begin(), s.end(), pred);
}

bool ValidIdentity(std::string_view s) {
  return !s.empty() && s.size() <= kMaxIdentityLength && AllOf(s, IsIdentityChar);
}

// Equal in time that depends on the lengths only, not on where the bytes differ.
bool ConstantTimeEquals(std::string_view a, std::string_view b) {
  unsigned char diff = a.size() == b.size() ? 0 : 1;
  const std::size_t n = std::max(a.size(), b.size());
  for (std::size_t i = 0; i < n; ++i) {
    const unsigned char x = i < a.size() ? static_cast<unsigned char>(a[i]) : 0;
    const unsigned char y = i < b.size() ? static_cast<unsigned char>(b[i]) : 0;
    diff |= x ^ y;
  }
  return diff == 0;
}

absl::Status LineError(int line, std::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat("line ", line, ": ", AbslView(what)));
}

// The value of "Bearer VALUE" (the scheme is case-insensitive), or empty.
std::string_view BearerValue(std::string_view header) {
  constexpr std::string_view kScheme = "bearer ";
  if (header.size() <= kScheme.size()) return {};
  if (absl::AsciiStrToLower(AbslView(header.substr(0, kScheme.size()))) != kScheme) return {};
  header.remove_prefix(kScheme.size());
  while (!header.empty() && header.front() == ' ') header.remove_prefix(1);
  while (!header.empty() && header.back() == ' ') header.remove_suffix(1);
  return header;
}

}  // namespace

std::string_view RoleName(Role role) {
  switch (role) {
    case Role::kViewer:
      return "viewer";
    case Role::kEditor:
      return "editor";
    case Role::kAdmin:
      return "admin";
  }
  return "unknown";
}

absl::StatusOr<TokenTable> TokenTable::Parse(std::string_view text) {
  TokenTable table;
  std::set<std::string, std::less<>> tokens, cert_identities;
  int line_number = 0;
  std::size_t pos = 0;
  while (pos < text.size()) {
    std::size_t end = text.find('\n', pos);
    if (end == std::string_view::npos) end = text.size();
    std::string_view line = text.substr(pos, end - pos);
    pos = end + 1;
    ++line_number;
    std::vector<std::string_view> fields;
    std::size_t i = 0;
    while (i < line.size()) {
      while (i < line.size() && (line[i] == ' ' || line[i] == '\t' || line[i] == '\r')) ++i;
      if (i >= line.size()) break;
      std::size_t j = i;
      while (j < line.size() && line[j] != ' ' && line[j] != '\t' && line[j] != '\r') ++j;
      std::string_view field = line.substr(i, j - i);
      if (field.front() == '#') break;  // a comment to the end of the line
      fields.push_back(field);
      i = j;
    }
    if (fields.empty()) continue;
    if (fields.size() < 3) {
      return LineError(line_number, "expected TOKEN ROLE IDENTITY [SESSION-PATTERN]");
    }
    if (fields.size() > 4) return LineError(line_number, "more than four fields");
    TokenEntry entry;
    entry.line = line_number;
    const bool cert = fields[0] == "cert";
    if (!cert) {
      if (fields[0].size() < kMinTokenLength) {
        return LineError(line_number, absl::StrCat("the token is shorter than ", kMinTokenLength,
                                                   " characters"));
      }
      if (fields[0].size() > kMaxTokenLength) {
        return LineError(line_number,
                         absl::StrCat("the token is longer than ", kMaxTokenLength, " characters"));
      }
      if (!AllOf(fields[0], IsTokenChar)) {
        return LineError(line_number, "the token has characters outside [A-Za-z0-9._~+/=-]");
      }
      if (!tokens.insert(std::string(fields[0])).second) {
        return LineError(line_number, "the same token is on an earlier line");
      }
      entry.token = std::string(fields[0]);
    }
    if (fields[1] == "viewer") {
      entry.role = Role::kViewer;
    } else if (fields[1] == "editor") {
      entry.role = Role::kEditor;
    } else if (fields[1] == "admin") {
      entry.role = Role::kAdmin;
    } else {
      return LineError(line_number, "the role must be viewer, editor or admin");
    }
    if (!ValidIdentity(fields[2])) {
      return LineError(line_number, absl::StrCat("the identity must be 1..", kMaxIdentityLength,
                                                 " characters of [A-Za-z0-9._@-]"));
    }
    entry.identity = std::string(fields[2]);
    if (cert && !cert_identities.insert(entry.identity).second) {
      return LineError(line_number, "a certificate rule for this identity is on an earlier line");
    }
    if (fields.size() == 4) {
      if (entry.role == Role::kAdmin) {
        return LineError(line_number, "admin reaches every session: remove the session pattern");
      }
      entry.session_pattern = std::string(fields[3]);
    }
    table.entries_.push_back(std::move(entry));
  }
  if (table.entries_.empty()) {
    return absl::InvalidArgumentError("no entries (TOKEN ROLE IDENTITY [SESSION-PATTERN] lines)");
  }
  return table;
}

absl::StatusOr<TokenTable> TokenTable::Load(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat(path, ": cannot open"));
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) return absl::DataLossError(absl::StrCat(path, ": read error"));
  absl::StatusOr<TokenTable> table = Parse(text);
  if (!table.ok()) {
    return absl::Status(table.status().code(), absl::StrCat(path, ": ", table.status().message()));
  }
  return table;
}

const TokenEntry* TokenTable::FindToken(std::string_view token) const {
  const TokenEntry* found = nullptr;
  for (const TokenEntry& e : entries_) {  // every entry, whatever matched before
    if (!e.token.empty() && ConstantTimeEquals(e.token, token)) found = &e;
  }
  return found;
}

const TokenEntry* TokenTable::FindCertificate(std::span<const std::string> identities) const {
  for (const TokenEntry& e : entries_) {
    if (!e.token.empty()) continue;
    if (std::find(identities.begin(), identities.end(), e.identity) != identities.end()) return &e;
  }
  return nullptr;
}

std::size_t TokenTable::tokens() const {
  return static_cast<std::size_t>(std::count_if(
      entries_.begin(), entries_.end(), [](const TokenEntry& e) { return !e.token.empty(); }));
}

std::size_t TokenTable::certificate_rules() const { return entries_.size() - tokens(); }

bool Caller::CanSee(std::string_view name) const {
  if (SeesEverySession()) return true;
  const std::string n(name);
  return fnmatch(session_pattern.c_str(), n.c_str(), 0) == 0;
}

absl::Status Caller::Require(Role needed) const {
  if (static_cast<int>(role) >= static_cast<int>(needed)) return absl::OkStatus();
  return absl::PermissionDeniedError(
      absl::StrCat("permission denied: this call needs the ", AbslView(RoleName(needed)), " role"));
}

absl::StatusOr<std::string> Caller::ClientFor(std::string_view requested) const {
  if (!authenticated) return requested.empty() ? peer : std::string(requested);
  if (requested.empty() || requested == identity) return identity;
  std::string_view label = requested;
  const std::size_t slash = requested.find('/');
  if (slash != std::string_view::npos) {
    if (requested.substr(0, slash) != identity) {
      return absl::PermissionDeniedError(
          "client: may only name the caller's own identity or a sub-client of it (IDENTITY/LABEL)");
    }
    label = requested.substr(slash + 1);
  }
  if (label.empty() || label.size() > kMaxClientLabelLength || !AllOf(label, IsLabelChar)) {
    return absl::InvalidArgumentError(absl::StrCat("client: a sub-client label is 1..",
                                                   kMaxClientLabelLength,
                                                   " characters of [A-Za-z0-9._-]"));
  }
  return absl::StrCat(identity, "/", AbslView(label));
}

std::string Caller::LogName() const {
  if (!authenticated) return peer;
  return absl::StrCat(identity, " (", AbslView(RoleName(role)), ")");
}

absl::Status Unauthenticated() {
  return absl::UnauthenticatedError(
      "authentication required: send a valid bearer token or a client certificate");
}

absl::Status SessionNotVisible(std::string_view id_or_name) {
  return absl::NotFoundError(absl::StrCat("no session '", AbslView(id_or_name), "'"));
}

Authenticator::Authenticator(std::shared_ptr<const TokenTable> table)
    : enabled_(table != nullptr), table_(std::move(table)) {}

void Authenticator::Replace(std::shared_ptr<const TokenTable> table) {
  if (table == nullptr) return;
  std::lock_guard<std::mutex> lock(mu_);
  table_ = std::move(table);
  ++generation_;
}

std::uint64_t Authenticator::generation() const {
  std::lock_guard<std::mutex> lock(mu_);
  return generation_;
}

absl::StatusOr<Caller> Authenticator::Authenticate(const grpc::ServerContextBase& context) const {
  Caller caller;
  caller.peer = context.peer();
  if (!enabled_) return caller;
  std::shared_ptr<const TokenTable> table;
  {
    std::lock_guard<std::mutex> lock(mu_);
    table = table_;
  }
  const auto& metadata = context.client_metadata();
  const auto [first, last] = metadata.equal_range("authorization");
  const TokenEntry* entry = nullptr;
  if (first != last) {
    if (std::next(first) != last) return Unauthenticated();  // more than one credential
    const std::string_view header(first->second.data(), first->second.size());
    const std::string_view token = BearerValue(header);
    if (token.empty()) return Unauthenticated();
    entry = table->FindToken(token);
  } else {
    const std::shared_ptr<const grpc::AuthContext> auth = context.auth_context();
    if (auth != nullptr && auth->IsPeerAuthenticated()) {
      std::vector<std::string> identities;
      for (const grpc::string_ref& id : auth->GetPeerIdentity()) {
        identities.emplace_back(id.data(), id.size());
      }
      entry = table->FindCertificate(identities);
    }
  }
  if (entry == nullptr) return Unauthenticated();
  caller.authenticated = true;
  caller.identity = entry->identity;
  caller.role = entry->role;
  caller.session_pattern = entry->session_pattern;
  return caller;
}

}  // namespace scanclean::service
