// SessionStore: the durable home of sessions, a SQLite database in WAL mode (DESIGN.md §7).
#ifndef SCANCLEAN_SERVER_SESSION_SESSION_STORE_H_
#define SCANCLEAN_SERVER_SESSION_SESSION_STORE_H_

#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/edit.h"
#include "server/core/point_set.h"
#include "server/core/selection.h"
#include "server/session/session.h"

struct sqlite3;
struct sqlite3_stmt;

namespace scanclean {

// Which history stack a journaled delta is on (undo stack, redo stack, or neither).
enum class HistoryStack : int { kNone = 0, kUndo = 1, kRedo = 2 };

// A session as recovered from the store: the snapshot with the journal replayed on top, the
// undo/redo stacks (oldest first) and the per-client selections.
struct RecoveredSession {
  SessionSummary summary;
  PointSet points;
  std::uint64_t version = 0;
  std::vector<std::shared_ptr<const Delta>> undo;
  std::vector<std::shared_ptr<const Delta>> redo;
  std::map<std::string, Selection> selections;
};

// The history bookkeeping that travels with one journaled delta, applied in the same
// transaction.
struct HistoryChange {
  HistoryStack stack = HistoryStack::kNone;  // where the new delta goes
  bool clear_redo = false;                   // a new edit empties the redo stack
  std::vector<std::uint64_t> unstacked;      // versions leaving either stack
};

// Tables (one database, `scanclean.db` under the data directory):
//   sessions   the catalog: id, unique name, creation time, version, point count, bounds,
//              schema, undo/redo depth, snapshot version and the journal size since then;
//   snapshots  the points at the snapshot version, one row per column chunk (at most
//              `snapshot_chunk_points` points), each with an XXH3 checksum;
//   journal    every delta after the snapshot (and older ones still on a history stack),
//              encoded by EncodeDelta, checksummed, tagged with its history stack;
//   selections one row per (session, client), the ids packed, checksummed.
// A session's state is the snapshot with the journal rows above the snapshot version replayed
// in order. After `snapshot_every_deltas` deltas or `snapshot_every_bytes` journal bytes the
// session writes a new snapshot and journal rows below it that no stack needs are dropped.
//
// SQLite errors are caught here and returned as absl::Status (Internal for I/O failures,
// DataLoss for checksum or format mismatches, NotFound for unknown sessions). Thread-safe:
// one connection, serialised by a mutex.
class SessionStore {
 public:
  struct Options {
    std::size_t snapshot_every_deltas = 512;
    std::size_t snapshot_every_bytes = 128u << 20;
    std::size_t snapshot_chunk_points = 1u << 20;
  };

  // Opens (creating if needed) the database at `path`.
  static absl::StatusOr<std::unique_ptr<SessionStore>> Open(const std::string& path,
                                                            const Options& options);
  static absl::StatusOr<std::unique_ptr<SessionStore>> Open(const std::string& path);
  ~SessionStore();
  SessionStore(const SessionStore&) = delete;
  SessionStore& operator=(const SessionStore&) = delete;

  const std::string& path() const { return path_; }

  // The catalog (no point data is read).
  absl::StatusOr<std::vector<SessionSummary>> ListSessions();
  // Catalog entry of the session whose id or name is `id_or_name`; NotFound otherwise.
  absl::StatusOr<SessionSummary> FindSession(std::string_view id_or_name);

  // Registers a new session and writes its first snapshot at `summary.version`.
  // AlreadyExists when the id or the name is taken.
  absl::Status CreateSession(const SessionSummary& summary, const PointSet& points);
  // Removes every row of the session; NotFound when unknown.
  absl::Status DeleteSession(std::string_view id);

  // Journals one committed delta together with the catalog state after it (`after`) and the
  // history change, in one transaction; durable (WAL, synchronous=NORMAL) when it returns.
  // Writes only the delta, so its cost is O(delta). Sets `*snapshot_due` when the journal has
  // grown past the snapshot thresholds.
  absl::Status AppendDelta(const SessionSummary& after, const Delta& delta, std::string_view tool,
                           std::string_view client, const HistoryChange& history,
                           bool* snapshot_due);
  // Takes versions off the history stacks (budget trimming outside an edit).
  absl::Status UnstackHistory(std::string_view session_id, std::span<const std::uint64_t> versions);
  // Writes a snapshot of `points` at `summary.version` and drops the journal rows it covers
  // that no history stack refers to.
  absl::Status WriteSnapshot(const SessionSummary& summary, const PointSet& points);
  // Replaces the stored selection of (session, client).
  absl::Status SaveSelection(std::string_view session_id, std::string_view client,
                             const Selection& selection);

  // Recovers the session to its last committed version (snapshot + journal replay) with its
  // history and selections. DataLoss with the failing table and row when a checksum does not
  // match or an entry is malformed.
  absl::StatusOr<RecoveredSession> LoadSession(std::string_view id);

  // Number of journal rows of a session (tests and diagnostics).
  absl::StatusOr<std::size_t> JournalRows(std::string_view session_id);

 private:
  class Statement;
  SessionStore(std::string path, const Options& options, sqlite3* db);
  absl::Status Exec(const char* sql);
  absl::StatusOr<sqlite3_stmt*> Prepare(const char* sql);
  absl::Status Error(std::string_view what) const;
  absl::Status WriteSnapshotLocked(const SessionSummary& summary, const PointSet& points);
  absl::StatusOr<SessionSummary> FindSessionLocked(std::string_view id_or_name);

  std::string path_;
  Options options_;
  sqlite3* db_ = nullptr;
  std::map<std::string, sqlite3_stmt*, std::less<>> statements_;
  std::mutex mu_;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_SESSION_SESSION_STORE_H_
