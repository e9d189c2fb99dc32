// SessionManager: creates, finds, lists and deletes sessions over one store (DESIGN.md §5, §7).
#ifndef SCANCLEAN_SERVER_SESSION_SESSION_MANAGER_H_
#define SCANCLEAN_SERVER_SESSION_SESSION_MANAGER_H_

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

namespace scanclean {

// True for strings of the form session ids have: "s-" and 12 hexadecimal digits. Such strings
// are looked up as ids only, and no session may be named like that (a name must never be
// mistaken for another session's id, before or after a restart).
bool LooksLikeSessionId(std::string_view text);

// A session's id and name, without its points.
struct SessionRef {
  std::string id;
  std::string name;
};

// Owns the store and the loaded sessions. Sessions are loaded lazily on Get (snapshot +
// journal replay) and stay loaded until Delete or destruction; destroying the manager closes
// every session it handed out (their later edits fail). Thread-safe: a load runs outside the
// manager's mutex (other sessions are found, created and listed meanwhile); concurrent Gets
// of a session being loaded wait for that one load.
class SessionManager {
 public:
  struct Options {
    std::string data_dir;  // empty = in memory only; else <data_dir>/scanclean.db
    Session::Options session;
    SessionStore::Options store;
  };

  static absl::StatusOr<std::unique_ptr<SessionManager>> Open(const Options& options);
  ~SessionManager();
  SessionManager(const SessionManager&) = delete;
  SessionManager& operator=(const SessionManager&) = delete;

  // A new session called `name` (unique, 1..256 characters, no control characters, not of the
  // form of an id) over `points`, at version 0, with a fresh id "s-" followed by 12 hex digits.
  // AlreadyExists when the name is taken.
  absl::StatusOr<std::shared_ptr<Session>> Create(std::string name, PointSet points);
  // The session with this id (when `id_or_name` looks like an id) or else this name; NotFound
  // otherwise.
  absl::StatusOr<std::shared_ptr<Session>> Get(std::string_view id_or_name);
  // The id and name Get would find, from the loaded sessions or the catalog; loads nothing.
  absl::StatusOr<SessionRef> Resolve(std::string_view id_or_name);
  // Summaries from the catalog (no point data is loaded), in creation order.
  std::vector<SessionSummary> List() const;
  // Removes the session and its stored data; NotFound when unknown.
  absl::Status Delete(std::string_view id_or_name);

  // The store, or null for an in-memory manager.
  SessionStore* store() const { return store_.get(); }

 private:
  explicit SessionManager(const Options& options) : options_(options) {}
  using LoadResult = absl::StatusOr<std::shared_ptr<Session>>;
  std::shared_ptr<Session> FindLoadedLocked(std::string_view id_or_name) const;
  // The catalog entry of `id_or_name` by the same rule as FindLoadedLocked (the store has its
  // own lock: callers need not hold mu_).
  absl::StatusOr<SessionSummary> FindStored(std::string_view id_or_name) const;
  std::string NewIdLocked();
  // Loads the session `id` from the store (no lock held) and registers it.
  LoadResult Load(const std::string& id);

  const Options options_;
  std::unique_ptr<SessionStore> store_;
  mutable std::mutex mu_;
  std::map<std::string, std::shared_ptr<Session>, std::less<>> sessions_;       // by id
  std::map<std::string, std::shared_future<LoadResult>, std::less<>> loading_;  // by id
  std::vector<std::string> creation_order_;  // ids, for in-memory listings
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_SESSION_SESSION_MANAGER_H_
