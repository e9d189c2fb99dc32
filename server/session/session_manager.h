// SessionManager: creates, finds, lists and deletes sessions, each in a file of its own
// (DESIGN.md §5, §7).
#ifndef SCANCLEAN_SERVER_SESSION_SESSION_MANAGER_H_
#define SCANCLEAN_SERVER_SESSION_SESSION_MANAGER_H_

#include <cstdint>
#include <functional>
#include <future>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/statusor.h"
#include "server/core/point_set.h"
#include "server/session/session.h"
#include "server/session/session_store.h"
#include "server/session/store_maintenance.h"

namespace scanclean {

class Catalog;

// True for strings of the form session ids have: "s-" and 12 hexadecimal digits. Such strings
// are looked up as ids only, and no session may be named like that (a name must never be
// mistaken for another session's id, before or after a restart).
bool LooksLikeSessionId(std::string_view text);

// A session's id and name, without its points.
struct SessionRef {
  std::string id;
  std::string name;
};

// A session the store cannot serve, and why (what is damaged, what is lost).
struct DamagedSession {
  std::string id;
  std::string name;
  std::string reason;
};

// Damage the store found: sessions that answer DATA_LOSS (every other session serves), and
// notices about the catalog (rows it could not use, a damaged catalog rebuilt from the
// session files). Empty when the store is intact.
struct StoreHealth {
  std::vector<DamagedSession> damaged;
  std::vector<std::string> notices;
  bool intact() const { return damaged.empty() && notices.empty(); }
};

// Owns the store and the loaded sessions. On disk, under `data_dir`: `catalog.db` (ids,
// names, creation times) and `sessions/<id>.db`, one SQLite file per session
// (session_store.h), so that damage to one file touches one session. Open checks every
// session file (header, size, the meta row, the journal's versions, a write-ahead log lost
// after an unclean stop) without loading its points; a damaged session is listed with its
// damage and answers DATA_LOSS, naming what is damaged and what is lost, while every other
// session serves. The catalog is rebuilt from the session files when it is damaged, and a
// store in the single-file layout of earlier versions (`scanclean.db`) is migrated on first
// open (the old file is kept as `scanclean.db.migrated`).
//
// Sessions are loaded lazily on Get (snapshot + journal replay) and stay loaded until Delete
// or destruction; destroying the manager closes every session it handed out (their later
// edits fail). Journal snapshots and checkpoints run on the manager's maintenance thread.
// Thread-safe: a load runs outside the manager's mutex (other sessions are found, created
// and listed meanwhile); concurrent Gets of a session being loaded wait for that one load.
class SessionManager {
 public:
  struct Options {
    std::string data_dir;  // empty = in memory only
    Session::Options session;
    SessionStore::Options store;
  };

  static absl::StatusOr<std::unique_ptr<SessionManager>> Open(const Options& options);
  ~SessionManager();
  SessionManager(const SessionManager&) = delete;
  SessionManager& operator=(const SessionManager&) = delete;

  // The longest session name, in bytes (the service checks it before it reads any points).
  static constexpr std::size_t kMaxNameBytes = 256;

  // A new session called `name` (unique, 1..256 characters, no control characters, not of the
  // form of an id) over `points`, at version 0, with a fresh id "s-" followed by 12 hex digits.
  // AlreadyExists when the name is taken.
  absl::StatusOr<std::shared_ptr<Session>> Create(std::string name, PointSet points);
  // The session with this id (when `id_or_name` looks like an id) or else this name; NotFound
  // otherwise, DataLoss (naming what is damaged and lost) for a damaged session.
  absl::StatusOr<std::shared_ptr<Session>> Get(std::string_view id_or_name);
  // The id and name Get would find (a damaged session too); loads nothing.
  absl::StatusOr<SessionRef> Resolve(std::string_view id_or_name) const;
  // Summaries of every session (damaged ones with `damage` set), in creation order; loaded
  // sessions report their committed version, others what their file said when checked.
  std::vector<SessionSummary> List() const;
  // Removes the session and its stored data (a damaged one too); NotFound when unknown.
  absl::Status Delete(std::string_view id_or_name);

  StoreHealth Health() const;
  // Called (no lock held) whenever the damaged sessions change after Open: damage found on
  // the finding thread (e.g. a load finds a checksum that does not match), a damaged session
  // deleted on the deleting thread.
  void SetDamageListener(std::function<void()> listener);

  // A consistent copy of the store in `dir` (created; must be empty or absent): the catalog
  // and every session file, each through SQLite's online backup API while edits go on.
  // Damaged sessions are skipped and named in `*skipped`. FailedPrecondition in memory.
  absl::Status Backup(const std::string& dir, std::vector<DamagedSession>* skipped);

  // Waits until the background store work posted so far is done (tests, benchmarks).
  void DrainMaintenance();

  const std::string& data_dir() const { return options_.data_dir; }
  // The file of session `id` (empty in memory).
  std::string SessionPath(std::string_view id) const;
  // The store of a loaded session, or null (tests and diagnostics).
  std::shared_ptr<SessionStore> StoreOf(std::string_view id) const;

 private:
  using LoadResult = absl::StatusOr<std::shared_ptr<Session>>;
  struct Entry {
    std::string id;
    std::string name;
    std::int64_t created_unix_ms = 0;
    SessionSummary summary;    // what the file said (until loaded)
    std::string damage;        // non-empty: the session answers DATA_LOSS with it
    bool log_checked = false;  // Open saw the file's write-ahead log
    std::shared_ptr<Session> session;
    std::shared_ptr<SessionStore> store;
    std::shared_future<LoadResult> loading;
  };

  explicit SessionManager(const Options& options);
  absl::Status OpenStore();
  absl::Status Reconcile(const std::string& catalog_replaced);
  Entry* FindLocked(std::string_view id_or_name);
  const Entry* FindLocked(std::string_view id_or_name) const;
  std::string NewIdLocked();
  LoadResult Load(const std::string& id, bool log_checked);
  void MarkDamagedLocked(Entry* entry, std::string reason);

  const Options options_;
  std::unique_ptr<Catalog> catalog_;
  std::unique_ptr<StoreMaintenance> maintenance_;
  mutable std::mutex mu_;
  std::map<std::string, Entry, std::less<>> entries_;      // by id
  std::map<std::string, std::string, std::less<>> names_;  // name -> id
  std::vector<std::string> order_;                         // ids in creation order
  std::vector<std::string> notices_;
  std::function<void()> damage_listener_;  // under mu_
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_SESSION_SESSION_MANAGER_H_
