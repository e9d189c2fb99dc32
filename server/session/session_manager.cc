#include "server/session/session_manager.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <filesystem>
#include <random>
#include <set>
#include <system_error>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "server/core/log_text.h"
#include "server/core/status_util.h"
#include "server/session/catalog.h"
#include "server/session/sqlite_db.h"
#include "server/session/store_format.h"
#include "server/session/store_migration.h"

namespace scanclean {
namespace {

namespace fs = std::filesystem;

constexpr char kDeletedSuffix[] = ".deleted";

absl::Status NoSession(std::string_view id_or_name) {
  return absl::NotFoundError(absl::StrCat("no session '", AbslView(id_or_name), "'"));
}

std::string SessionsDir(const std::string& data_dir) {
  return (fs::path(data_dir) / "sessions").string();
}

// Removes `path` and its write-ahead log and shared-memory files.
void RemoveDatabaseFiles(const std::string& path) {
  std::error_code ec;
  for (const char* suffix : {"", "-wal", "-shm"}) fs::remove(path + suffix, ec);
}

// Moves `path` (and its log files) to `path` + kDeletedSuffix: a deletion under way.
absl::Status MarkDeleted(const std::string& path) {
  std::error_code ec;
  for (const char* suffix : {"-wal", "-shm", ""}) {
    const std::string from = path + suffix;
    if (!fs::exists(from, ec)) continue;
    fs::rename(from, absl::StrCat(path, kDeletedSuffix, suffix), ec);
    if (ec) return absl::InternalError(absl::StrCat("cannot delete '", from, "': ", ec.message()));
  }
  return absl::OkStatus();
}

}  // namespace

bool LooksLikeSessionId(std::string_view text) {
  if (text.size() != 14 || !text.starts_with("s-")) return false;
  for (const char c : text.substr(2)) {
    if (!absl::ascii_isxdigit(static_cast<unsigned char>(c))) return false;
  }
  return true;
}

SessionManager::SessionManager(const Options& options) : options_(options) {}

absl::StatusOr<std::unique_ptr<SessionManager>> SessionManager::Open(const Options& options) {
  std::unique_ptr<SessionManager> manager(new SessionManager(options));
  if (options.data_dir.empty()) return manager;
  if (auto s = manager->OpenStore(); !s.ok()) return s;
  return manager;
}

SessionManager::~SessionManager() {
  std::vector<std::shared_ptr<Session>> sessions;
  {
    std::lock_guard lock(mu_);
    for (auto& [id, entry] : entries_) {
      if (entry.session != nullptr) sessions.push_back(entry.session);
    }
  }
  for (auto& session : sessions) session->Close();
  maintenance_.reset();  // runs queued snapshot writes, then joins
  std::lock_guard lock(mu_);
  entries_.clear();  // the last references to the stores: they close cleanly
}

absl::Status SessionManager::OpenStore() {
  const std::string& dir = options_.data_dir;
  std::error_code ec;
  fs::create_directories(SessionsDir(dir), ec);
  if (ec) {
    return absl::UnavailableError(
        absl::StrCat("cannot create the data directory '", dir, "': ", ec.message()));
  }
  if (auto s = store::MigrateSingleFileStore(dir, options_.store); !s.ok()) return s;
  std::string replaced;
  absl::StatusOr<std::unique_ptr<Catalog>> catalog =
      Catalog::Open((fs::path(dir) / "catalog.db").string(), &replaced);
  if (!catalog.ok()) return catalog.status();
  catalog_ = *std::move(catalog);
  // Deletions a crash interrupted: the file was already marked, finish them.
  for (const auto& file : fs::directory_iterator(SessionsDir(dir), ec)) {
    const std::string name = file.path().filename().string();
    const std::size_t at = name.find(".db.deleted");
    if (at == std::string::npos) continue;
    catalog_->Remove(name.substr(0, at)).IgnoreError();
    fs::remove(file.path(), ec);
  }
  maintenance_ = std::make_unique<StoreMaintenance>();
  return Reconcile(replaced);
}

absl::Status SessionManager::Reconcile(const std::string& catalog_replaced) {
  absl::StatusOr<CatalogContents> contents = catalog_->Read();
  if (!contents.ok()) return contents.status();
  std::lock_guard lock(mu_);
  for (const std::string& row : contents->malformed) {
    notices_.push_back(row);
    spdlog::error("session store: {}", row);
  }
  if (!catalog_replaced.empty()) {
    notices_.push_back(absl::StrCat("the catalog was damaged (", catalog_replaced,
                                    ") and was rebuilt from the session files"));
    spdlog::error("session store: {}", notices_.back());
  }
  std::map<std::string, CatalogEntry> listed;
  for (const CatalogEntry& e : contents->entries) listed.emplace(e.id, e);
  std::set<std::string> files;
  std::error_code ec;
  for (const auto& file : fs::directory_iterator(SessionsDir(options_.data_dir), ec)) {
    const fs::path& path = file.path();
    if (path.extension() == ".db" && LooksLikeSessionId(path.stem().string())) {
      files.insert(path.stem().string());
    }
  }
  std::set<std::string> ids = files;
  for (const auto& [id, e] : listed) ids.insert(id);
  for (const std::string& id : ids) {
    Entry entry;
    entry.id = id;
    entry.summary.id = id;
    auto row = listed.find(id);
    if (row != listed.end()) {
      entry.name = row->second.name;
      entry.created_unix_ms = row->second.created_unix_ms;
    }
    if (!files.contains(id)) {
      entry.damage = std::string(
          store::Damaged(id, absl::StrCat("its file '", SessionPath(id), "' is missing"))
              .message());
    } else {
      absl::StatusOr<StoredSessionInfo> info = SessionStore::Inspect(SessionPath(id), id);
      if (info.ok()) {
        entry.summary = info->summary;
        entry.log_checked = true;
        const bool repair = row == listed.end() || row->second.name != info->summary.name ||
                            row->second.created_unix_ms != info->created_unix_ms;
        entry.name = info->summary.name;
        entry.created_unix_ms = info->created_unix_ms;
        if (repair) {
          catalog_->Put({id, entry.name, entry.created_unix_ms}).IgnoreError();
          if (catalog_replaced.empty()) {
            notices_.push_back(
                absl::StrCat("the catalog entry of session '", id, "' was restored from its file"));
            spdlog::warn("session store: {}", notices_.back());
          }
        }
      } else {
        entry.damage = std::string(info.status().message());
      }
    }
    if (entry.name.empty()) entry.name = id;  // a damaged file the catalog does not name
    entry.summary.name = entry.name;
    if (auto taken = names_.find(entry.name); taken != names_.end()) {
      if (entry.damage.empty()) {
        entry.damage = absl::StrCat("session '", id, "' has the name of session '", taken->second,
                                    "' ('", entry.name, "')");
      }
    } else {
      names_.emplace(entry.name, id);
    }
    if (!entry.damage.empty()) spdlog::error("session {}: {}", id, entry.damage);
    entries_.emplace(id, std::move(entry));
  }
  for (const auto& [id, entry] : entries_) order_.push_back(id);
  std::stable_sort(order_.begin(), order_.end(), [&](const std::string& a, const std::string& b) {
    return entries_.at(a).created_unix_ms < entries_.at(b).created_unix_ms;
  });
  spdlog::info("session store at {}: {} sessions, {} damaged", options_.data_dir, entries_.size(),
               std::count_if(entries_.begin(), entries_.end(),
                             [](const auto& e) { return !e.second.damage.empty(); }));
  return absl::OkStatus();
}

std::string SessionManager::SessionPath(std::string_view id) const {
  if (options_.data_dir.empty()) return "";
  return (fs::path(SessionsDir(options_.data_dir)) / absl::StrCat(AbslView(id), ".db")).string();
}

SessionManager::Entry* SessionManager::FindLocked(std::string_view id_or_name) {
  // A string of the form of an id is an id only (a name of that form, stored before such
  // names were refused, is never taken for an id).
  if (LooksLikeSessionId(id_or_name)) {
    auto it = entries_.find(id_or_name);
    return it != entries_.end() ? &it->second : nullptr;
  }
  if (auto it = names_.find(id_or_name); it != names_.end()) {
    if (auto e = entries_.find(it->second); e != entries_.end()) return &e->second;
  }
  return nullptr;
}

const SessionManager::Entry* SessionManager::FindLocked(std::string_view id_or_name) const {
  return const_cast<SessionManager*>(this)->FindLocked(id_or_name);
}

std::string SessionManager::NewIdLocked() {
  static std::random_device device;
  for (;;) {
    const std::uint64_t bits =
        (static_cast<std::uint64_t>(device()) << 32 | device()) & 0xffffffffffffull;
    std::string id = absl::StrFormat("s-%012x", bits);
    if (entries_.contains(id)) continue;
    std::error_code ec;
    if (!options_.data_dir.empty() && fs::exists(SessionPath(id), ec)) continue;
    return id;
  }
}

void SessionManager::MarkDamagedLocked(Entry* entry, std::string reason) {
  spdlog::error("session {}: {}", entry->id, reason);
  entry->damage = std::move(reason);
}

absl::StatusOr<std::shared_ptr<Session>> SessionManager::Create(std::string name, PointSet points) {
  if (name.empty() || name.size() > kMaxNameBytes) {
    return absl::InvalidArgumentError(absl::StrCat("session name must have 1..", kMaxNameBytes,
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
  std::string id;
  {
    std::lock_guard lock(mu_);
    if (auto taken = names_.find(name); taken != names_.end()) {
      // Named after the session that holds the name, not the id this one would have had.
      return absl::AlreadyExistsError(
          absl::StrCat("a session named '", name, "' exists (", taken->second, ")"));
    }
    id = NewIdLocked();
    names_.emplace(name, id);  // reserved; the entry appears once the session exists
  }
  const std::int64_t created = store::NowUnixMs();
  std::shared_ptr<Session> session =
      Session::Create(id, name, std::move(points), 0, nullptr, options_.session);
  std::shared_ptr<SessionStore> store;
  absl::Status status = absl::OkStatus();
  if (catalog_ != nullptr) {
    const std::shared_ptr<const CommittedState> state = session->Committed();
    absl::StatusOr<std::unique_ptr<SessionStore>> created_store = SessionStore::Create(
        SessionPath(id), state->summary, created, *state->points, options_.store);
    if (created_store.ok()) {
      store = *std::move(created_store);
      status = catalog_->Add({id, name, created});
    } else {
      status = created_store.status();
    }
  }
  std::lock_guard lock(mu_);
  if (!status.ok()) {
    names_.erase(name);
    store.reset();
    RemoveDatabaseFiles(SessionPath(id));
    spdlog::warn("session {}: creating '{}' failed: {}", id, LogSafe(name),
                 std::string(status.message()));
    return status;
  }
  if (store != nullptr) session->AttachStore(store, maintenance_.get());
  Entry entry;
  entry.id = id;
  entry.name = name;
  entry.created_unix_ms = created;
  entry.summary = session->Summary();
  entry.session = session;
  entry.store = std::move(store);
  entries_.emplace(id, std::move(entry));
  order_.push_back(id);
  spdlog::info("session {}: created '{}' with {} points", id, LogSafe(name),
               session->Summary().points);
  return session;
}

SessionManager::LoadResult SessionManager::Load(const std::string& id, bool log_checked) {
  absl::StatusOr<std::unique_ptr<SessionStore>> opened =
      SessionStore::Open(SessionPath(id), id, options_.store, log_checked);
  if (!opened.ok()) return opened.status();
  std::shared_ptr<SessionStore> store = *std::move(opened);
  absl::StatusOr<RecoveredSession> recovered = store->Load();
  if (!recovered.ok()) return recovered.status();
  std::shared_ptr<Session> session =
      Session::Create(*std::move(recovered), store, options_.session, maintenance_.get());
  spdlog::debug("session {}: loaded '{}' at version {}", id, LogSafe(session->name()),
                session->version());
  return session;
}

absl::StatusOr<std::shared_ptr<Session>> SessionManager::Get(std::string_view id_or_name) {
  std::shared_future<LoadResult> pending;
  std::promise<LoadResult> promise;
  std::string id;
  bool log_checked = false;
  {
    std::lock_guard lock(mu_);
    Entry* entry = FindLocked(id_or_name);
    if (entry == nullptr) {
      return NoSession(id_or_name);
    }
    if (entry->session != nullptr) return entry->session;
    if (!entry->damage.empty()) return absl::DataLossError(entry->damage);
    if (entry->loading.valid()) {
      pending = entry->loading;
    } else {
      entry->loading = promise.get_future().share();
      id = entry->id;
      log_checked = entry->log_checked;
    }
  }
  if (pending.valid()) return pending.get();
  LoadResult result = Load(id, log_checked);
  std::function<void()> listener;
  {
    std::lock_guard lock(mu_);
    auto it = entries_.find(id);
    if (it == entries_.end()) {
      if (result.ok()) (*result)->Close();
      result = absl::NotFoundError(absl::StrCat("session '", id, "' was deleted"));
    } else {
      Entry& entry = it->second;
      entry.loading = {};
      entry.log_checked = true;  // the store now holds the file open
      if (result.ok()) {
        entry.session = *result;
        entry.store = (*result)->store();
      } else if (absl::IsDataLoss(result.status())) {
        MarkDamagedLocked(&entry, std::string(result.status().message()));
        listener = damage_listener_;
      } else {
        spdlog::error("session {}: loading failed: {}", id, std::string(result.status().message()));
      }
    }
  }
  promise.set_value(result);
  if (listener) listener();
  return result;
}

void SessionManager::SetDamageListener(std::function<void()> listener) {
  std::lock_guard lock(mu_);
  damage_listener_ = std::move(listener);
}

absl::StatusOr<SessionRef> SessionManager::Resolve(std::string_view id_or_name) const {
  std::lock_guard lock(mu_);
  const Entry* entry = FindLocked(id_or_name);
  if (entry == nullptr) return NoSession(id_or_name);
  return SessionRef{entry->id, entry->name};
}

std::vector<SessionSummary> SessionManager::List() const {
  std::lock_guard lock(mu_);
  std::vector<SessionSummary> out;
  out.reserve(order_.size());
  for (const std::string& id : order_) {
    auto it = entries_.find(id);
    if (it == entries_.end()) continue;
    const Entry& e = it->second;
    SessionSummary s = e.session != nullptr ? e.session->Summary() : e.summary;
    s.id = e.id;
    s.name = e.name;
    s.damage = e.damage;
    out.push_back(std::move(s));
  }
  return out;
}

absl::Status SessionManager::Delete(std::string_view id_or_name) {
  std::shared_future<LoadResult> pending;
  {
    std::lock_guard lock(mu_);
    Entry* entry = FindLocked(id_or_name);
    if (entry == nullptr) {
      return NoSession(id_or_name);
    }
    pending = entry->loading;
  }
  if (pending.valid()) pending.wait();  // deleting a session being loaded: after the load
  Entry entry;
  {
    std::lock_guard lock(mu_);
    Entry* found = FindLocked(id_or_name);
    if (found == nullptr) {
      return NoSession(id_or_name);
    }
    entry = std::move(*found);
    entries_.erase(entry.id);
    if (auto it = names_.find(entry.name); it != names_.end() && it->second == entry.id) {
      names_.erase(it);
    }
    std::erase(order_, entry.id);
  }
  if (entry.session != nullptr) entry.session->Close();
  if (entry.store != nullptr) entry.store->Detach();
  if (catalog_ != nullptr) {
    const std::string path = SessionPath(entry.id);
    if (auto s = MarkDeleted(path); !s.ok()) return s;
    if (auto s = catalog_->Remove(entry.id); !s.ok()) return s;
    RemoveDatabaseFiles(absl::StrCat(path, kDeletedSuffix));
  }
  spdlog::info("session {}: deleted", entry.id);
  if (!entry.damage.empty()) {
    std::function<void()> listener;
    {
      std::lock_guard lock(mu_);
      listener = damage_listener_;
    }
    if (listener) listener();  // one damaged session fewer
  }
  return absl::OkStatus();
}

StoreHealth SessionManager::Health() const {
  std::lock_guard lock(mu_);
  StoreHealth health;
  health.notices = notices_;
  for (const std::string& id : order_) {
    const Entry& e = entries_.at(id);
    if (!e.damage.empty()) health.damaged.push_back({e.id, e.name, e.damage});
  }
  return health;
}

absl::Status SessionManager::Backup(const std::string& dir, std::vector<DamagedSession>* skipped) {
  if (catalog_ == nullptr) {
    return absl::FailedPreconditionError("the sessions are in memory: there is no store to copy");
  }
  std::error_code ec;
  if (fs::exists(dir, ec) && !fs::is_empty(dir, ec)) {
    return absl::FailedPreconditionError(absl::StrCat("'", dir, "' is not empty"));
  }
  fs::create_directories(fs::path(dir) / "sessions", ec);
  if (ec) return absl::UnavailableError(absl::StrCat("cannot create '", dir, "': ", ec.message()));
  std::vector<std::pair<std::string, std::string>> sessions;  // id, damage
  {
    std::lock_guard lock(mu_);
    for (const std::string& id : order_) sessions.emplace_back(id, entries_.at(id).damage);
  }
  if (auto s = BackupDatabase((fs::path(options_.data_dir) / "catalog.db").string(),
                              (fs::path(dir) / "catalog.db").string());
      !s.ok()) {
    return s;
  }
  std::set<std::string> copied;
  for (const auto& [id, damage] : sessions) {
    const std::string dest = (fs::path(dir) / "sessions" / absl::StrCat(id, ".db")).string();
    absl::Status s = damage.empty() ? SessionStore::BackupFile(SessionPath(id), dest)
                                    : absl::DataLossError(damage);
    if (s.ok()) {
      copied.insert(id);
      continue;
    }
    RemoveDatabaseFiles(dest);
    if (absl::IsNotFound(s)) continue;  // deleted meanwhile
    if (!absl::IsDataLoss(s)) return s;
    if (skipped != nullptr) skipped->push_back({id, "", std::string(s.message())});
  }
  // The copy's catalog names exactly the sessions copied: not those skipped, deleted or
  // created while the files were copied.
  {
    std::string replaced;
    absl::StatusOr<std::unique_ptr<Catalog>> copy =
        Catalog::Open((fs::path(dir) / "catalog.db").string(), &replaced);
    if (!copy.ok()) return copy.status();
    absl::StatusOr<CatalogContents> contents = (*copy)->Read();
    if (!contents.ok()) return contents.status();
    for (const CatalogEntry& e : contents->entries) {
      if (!copied.contains(e.id)) {
        if (auto s = (*copy)->Remove(e.id); !s.ok()) return s;
      }
    }
  }
  spdlog::info("session store backed up to {} ({} sessions)", dir, copied.size());
  return absl::OkStatus();
}

void SessionManager::DrainMaintenance() {
  if (maintenance_ != nullptr) maintenance_->Drain();
}

std::shared_ptr<SessionStore> SessionManager::StoreOf(std::string_view id) const {
  std::lock_guard lock(mu_);
  const Entry* entry = FindLocked(id);
  return entry == nullptr ? nullptr : entry->store;
}

}  // namespace scanclean
