#include "server/session/session_manager.h"

#include <spdlog/spdlog.h>

#include <filesystem>
#include <random>
#include <system_error>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "server/core/log_text.h"
#include "server/core/status_util.h"

namespace scanclean {

namespace {
constexpr std::size_t kMaxNameLength = 256;

absl::Status NoSession(std::string_view id_or_name) {
  return absl::NotFoundError(absl::StrCat("no session '", AbslView(id_or_name), "'"));
}
}  // namespace

bool LooksLikeSessionId(std::string_view text) {
  if (text.size() != 14 || !text.starts_with("s-")) return false;
  for (const char c : text.substr(2)) {
    if (!absl::ascii_isxdigit(static_cast<unsigned char>(c))) return false;
  }
  return true;
}

absl::StatusOr<std::unique_ptr<SessionManager>> SessionManager::Open(const Options& options) {
  std::unique_ptr<SessionManager> manager(new SessionManager(options));
  if (!options.data_dir.empty()) {
    std::error_code ec;
    std::filesystem::create_directories(options.data_dir, ec);
    if (ec) {
      return absl::UnavailableError(absl::StrCat("cannot create the data directory '",
                                                 options.data_dir, "': ", ec.message()));
    }
    const std::string path = (std::filesystem::path(options.data_dir) / "scanclean.db").string();
    absl::StatusOr<std::unique_ptr<SessionStore>> store = SessionStore::Open(path, options.store);
    if (!store.ok()) return store.status();
    manager->store_ = *std::move(store);
    spdlog::debug("session store opened at {}", path);
  }
  return manager;
}

SessionManager::~SessionManager() {
  std::lock_guard lock(mu_);
  for (auto& [id, session] : sessions_) session->Close();
}

std::string SessionManager::NewIdLocked() {
  static std::random_device device;
  for (;;) {
    const std::uint64_t bits =
        (static_cast<std::uint64_t>(device()) << 32 | device()) & 0xffffffffffffull;
    std::string id = absl::StrFormat("s-%012x", bits);
    if (sessions_.contains(id)) continue;
    if (store_ != nullptr && store_->FindSession(id).ok()) continue;
    return id;
  }
}

std::shared_ptr<Session> SessionManager::FindLoadedLocked(std::string_view id_or_name) const {
  if (LooksLikeSessionId(id_or_name)) {
    auto it = sessions_.find(id_or_name);
    return it != sessions_.end() ? it->second : nullptr;
  }
  for (const auto& [id, session] : sessions_) {
    if (session->name() == id_or_name) return session;
  }
  return nullptr;
}

absl::StatusOr<SessionSummary> SessionManager::FindStored(std::string_view id_or_name) const {
  if (store_ == nullptr) return NoSession(id_or_name);
  absl::StatusOr<SessionSummary> found = store_->FindSession(id_or_name);
  if (!found.ok()) return found.status();
  // The catalog matches ids and names alike; keep only the match the rule allows (a name of
  // the form of an id, stored before such names were refused, is never taken for an id).
  const bool by_id = LooksLikeSessionId(id_or_name);
  if (by_id ? found->id != id_or_name : found->name != id_or_name) return NoSession(id_or_name);
  return found;
}

absl::StatusOr<std::shared_ptr<Session>> SessionManager::Create(std::string name, PointSet points) {
  if (name.empty() || name.size() > kMaxNameLength) {
    return absl::InvalidArgumentError(absl::StrCat("session name must have 1..", kMaxNameLength,
                                                   " characters, got ", name.size()));
  }
  if (HasControlCharacters(name)) {
    return absl::InvalidArgumentError(
        "session name must not contain control characters (U+0000..U+001F, U+007F)");
  }
  if (LooksLikeSessionId(name)) {
    return absl::InvalidArgumentError(
        "session name must not have the form of a session id (s- and 12 hex digits)");
  }
  std::lock_guard lock(mu_);
  for (const auto& [id, session] : sessions_) {
    if (session->name() == name) {
      return absl::AlreadyExistsError(
          absl::StrCat("a session named '", name, "' exists (", id, ")"));
    }
  }
  if (store_ != nullptr) {
    // Named after the session that holds the name, not the id this one would have had.
    if (absl::StatusOr<SessionSummary> taken = store_->FindSession(name);
        taken.ok() && taken->name == name) {
      return absl::AlreadyExistsError(
          absl::StrCat("a session named '", name, "' exists (", taken->id, ")"));
    }
  }
  std::string id = NewIdLocked();
  if (store_ != nullptr) {
    SessionSummary summary;
    summary.id = id;
    summary.name = name;
    summary.version = 0;
    summary.points = points.size();
    const Eigen::AlignedBox3f local = points.LocalBounds();
    if (!local.isEmpty()) {
      summary.world_bounds = Eigen::AlignedBox3d(points.origin() + local.min().cast<double>(),
                                                 points.origin() + local.max().cast<double>());
    }
    if (auto s = store_->CreateSession(summary, points); !s.ok()) {
      spdlog::warn("session {}: creating '{}' failed: {}", id, LogSafe(name),
                   std::string(s.message()));
      return s;
    }
  }
  std::shared_ptr<Session> session =
      Session::Create(id, name, std::move(points), 0, store_.get(), options_.session);
  spdlog::info("session {}: created '{}' with {} points", id, LogSafe(name),
               session->Summary().points);
  sessions_.emplace(id, session);
  creation_order_.push_back(id);
  return session;
}

absl::StatusOr<std::shared_ptr<Session>> SessionManager::Get(std::string_view id_or_name) {
  {
    std::lock_guard lock(mu_);
    if (auto session = FindLoadedLocked(id_or_name)) return session;
  }
  // The catalog resolves a name to its id (the store has its own lock).
  absl::StatusOr<SessionSummary> found = FindStored(id_or_name);
  if (!found.ok()) return found.status();
  const std::string& id = found->id;
  std::shared_future<LoadResult> pending;
  bool load_here = false;
  std::promise<LoadResult> promise;
  {
    std::lock_guard lock(mu_);
    if (auto it = sessions_.find(id); it != sessions_.end()) return it->second;
    if (auto it = loading_.find(id); it != loading_.end()) {
      pending = it->second;
    } else {
      pending = promise.get_future().share();
      loading_.emplace(id, pending);
      load_here = true;
    }
  }
  if (!load_here) return pending.get();
  LoadResult result = Load(id);
  {
    std::lock_guard lock(mu_);
    loading_.erase(id);
    if (result.ok()) {
      sessions_.emplace(id, *result);
      creation_order_.push_back(id);
    }
  }
  promise.set_value(result);
  return result;
}

SessionManager::LoadResult SessionManager::Load(const std::string& id) {
  absl::StatusOr<RecoveredSession> recovered = store_->LoadSession(id);
  if (!recovered.ok()) {
    if (!absl::IsNotFound(recovered.status())) {
      spdlog::error("session {}: recovery failed: {}", id,
                    std::string(recovered.status().message()));
    }
    return recovered.status();
  }
  std::shared_ptr<Session> session =
      Session::Create(*std::move(recovered), store_.get(), options_.session);
  spdlog::debug("session {}: loaded '{}' at version {}", id, LogSafe(session->name()),
                session->version());
  return session;
}

absl::StatusOr<SessionRef> SessionManager::Resolve(std::string_view id_or_name) {
  std::lock_guard lock(mu_);
  if (auto session = FindLoadedLocked(id_or_name))
    return SessionRef{session->id(), session->name()};
  absl::StatusOr<SessionSummary> stored = FindStored(id_or_name);
  if (!stored.ok()) return stored.status();
  return SessionRef{stored->id, stored->name};
}

std::vector<SessionSummary> SessionManager::List() const {
  std::lock_guard lock(mu_);
  if (store_ != nullptr) {
    absl::StatusOr<std::vector<SessionSummary>> listed = store_->ListSessions();
    if (listed.ok()) return *std::move(listed);
    spdlog::error("listing sessions failed: {}", std::string(listed.status().message()));
    return {};
  }
  std::vector<SessionSummary> out;
  for (const std::string& id : creation_order_) {
    if (auto it = sessions_.find(id); it != sessions_.end()) out.push_back(it->second->Summary());
  }
  return out;
}

absl::Status SessionManager::Delete(std::string_view id_or_name) {
  std::lock_guard lock(mu_);
  std::string id;
  if (auto session = FindLoadedLocked(id_or_name)) {
    id = session->id();
  } else {
    absl::StatusOr<SessionSummary> found = FindStored(id_or_name);
    if (!found.ok()) return found.status();
    id = found->id;
  }
  if (store_ != nullptr) {
    if (auto s = store_->DeleteSession(id); !s.ok() && !absl::IsNotFound(s)) return s;
  }
  if (auto it = sessions_.find(id); it != sessions_.end()) {
    it->second->Close();
    sessions_.erase(it);
  }
  std::erase(creation_order_, id);
  spdlog::info("session {}: deleted", id);
  return absl::OkStatus();
}

}  // namespace scanclean
