// SessionStore: the durable home of one session, its own SQLite database in WAL mode
// (DESIGN.md §7), so that damage to one session's file touches no other session.
#ifndef SCANCLEAN_SERVER_SESSION_SESSION_STORE_H_
#define SCANCLEAN_SERVER_SESSION_SESSION_STORE_H_

#include <atomic>
#include <cstdint>
#include <functional>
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
#include "server/core/interrupter.h"
#include "server/core/point_set.h"
#include "server/core/point_snapshot.h"
#include "server/core/selection.h"
#include "server/session/session.h"

struct sqlite3;

namespace scanclean {

class SqliteDb;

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

// What a look at a session file without loading it found.
struct StoredSessionInfo {
  SessionSummary summary;  // from the file's meta row
  std::int64_t created_unix_ms = 0;
  // True when the file was not closed cleanly (the server stopped without closing it).
  bool unclean = false;
};

// Tables of one session's file (`sessions/<id>.db` under the data directory):
//   meta       one row: layout, id, name, creation time, version, point count, bounds,
//              schema, undo/redo depth, the snapshot's version and generation, the journal
//              size since then, and whether the file was closed cleanly;
//   snapshots  the points at the snapshot version, one row per column chunk (at most
//              `snapshot_chunk_points` points), each with an XXH3 checksum, tagged with the
//              snapshot generation (a new snapshot is written beside the current one and
//              switched to in one short transaction);
//   journal    every delta after the snapshot (and older ones still on a history stack),
//              encoded by EncodeDelta, checksummed, tagged with its history stack;
//   selections one row per client, the ids packed, checksummed.
// The session's state is the snapshot with the journal rows above the snapshot version
// replayed in order.
//
// Durability: WAL with synchronous=NORMAL, so a committed transaction survives a crash of the
// process. The file records whether it was closed cleanly; opened after an unclean stop
// without its write-ahead log, it is reported as damaged (the edits in the lost log cannot be
// told from none). Checkpoints never run inside a commit: `Checkpoint` (from a maintenance
// thread, on a connection of its own) copies the log into the file.
//
// SQLite errors are caught here and returned as absl::Status (DataLoss for damage, with the
// table and row; Internal for other I/O failures). Thread-safe: one connection for the
// session's writes, serialised by a mutex held only for one short transaction at a time.
class SessionStore {
 public:
  struct Options {
    std::size_t snapshot_every_deltas = 512;
    std::size_t snapshot_every_bytes = 128u << 20;
    std::size_t snapshot_chunk_points = 1u << 16;
    // Write-ahead log pages (4 KiB) after which a commit asks for a checkpoint.
    int checkpoint_pages = 4096;
    // Called on the writing thread after each row of a background snapshot is committed, no
    // lock held (tests: edits commit between the rows).
    std::function<void()> after_snapshot_row;
  };

  // Creates the file of a new session (it must not exist) with its first snapshot.
  static absl::StatusOr<std::unique_ptr<SessionStore>> Create(const std::string& path,
                                                              const SessionSummary& summary,
                                                              std::int64_t created_unix_ms,
                                                              const PointSnapshot& points,
                                                              const Options& options);
  // Opens an existing file for the session `id` and checks it (header, size, the meta row,
  // the journal's versions, the write-ahead log after an unclean stop unless
  // `log_checked`). DataLoss says what is damaged and what is lost.
  static absl::StatusOr<std::unique_ptr<SessionStore>> Open(const std::string& path,
                                                            std::string_view id,
                                                            const Options& options,
                                                            bool log_checked = false);
  // The same checks without keeping the file open, and what the meta row says.
  static absl::StatusOr<StoredSessionInfo> Inspect(const std::string& path, std::string_view id);
  ~SessionStore();  // closes cleanly
  SessionStore(const SessionStore&) = delete;
  SessionStore& operator=(const SessionStore&) = delete;

  const std::string& path() const { return path_; }
  const std::string& id() const { return id_; }

  // Journals one committed delta together with the state after it (`after`) and the
  // history change, in one transaction; durable when it returns. Writes only the delta, so
  // its cost is O(delta). Sets `*snapshot_due` when the journal has grown past the snapshot
  // thresholds. FailedPrecondition once the store was detached (Detach).
  absl::Status AppendDelta(const SessionSummary& after, const Delta& delta, std::string_view tool,
                           std::string_view client, const HistoryChange& history,
                           bool* snapshot_due);
  // Takes versions off the history stacks (budget trimming outside an edit).
  absl::Status UnstackHistory(std::span<const std::uint64_t> versions);
  // Replaces the stored selection of `client`.
  absl::Status SaveSelection(std::string_view client, const Selection& selection);

  // Writes a snapshot of `points` at `summary.version` beside the current one, a column
  // chunk per transaction (edits interleave), then switches to it and drops the journal rows
  // it covers that no history stack refers to. For a maintenance thread. Cancelled (and the
  // old snapshot kept) when `interrupter` is cancelled or the store is detached.
  absl::Status WriteSnapshot(const SessionSummary& summary, const PointSnapshot& points,
                             const Interrupter* interrupter = nullptr);
  // Copies the write-ahead log into the database file (a passive checkpoint on a connection
  // of its own: commits go on meanwhile). For a maintenance thread.
  absl::Status Checkpoint();
  // True once a commit found the log past `checkpoint_pages` (cleared by Checkpoint).
  bool checkpoint_due() const { return checkpoint_due_.load(); }
  // A consistent copy of the session file at `path` in `dest` (SQLite's online backup API,
  // from a connection of its own: commits go on meanwhile), marked closed cleanly.
  static absl::Status BackupFile(const std::string& path, const std::string& dest);

  // Claims the session's next background job of each kind; false while one is pending.
  // The job calls the matching Done when it ends.
  bool ClaimSnapshot() { return !snapshot_pending_.exchange(true); }
  void SnapshotDone() { snapshot_pending_.store(false); }
  bool ClaimCheckpoint() { return checkpoint_due_.load() && !checkpoint_pending_.exchange(true); }
  void CheckpointDone() { checkpoint_pending_.store(false); }

  // Recovers the session to its last committed version (snapshot + journal replay) with its
  // history and selections. DataLoss with the failing table and row when a checksum does not
  // match or an entry is malformed.
  absl::StatusOr<RecoveredSession> Load();

  // Later writes fail with FailedPrecondition (the session is being deleted).
  void Detach();

  // Number of journal rows (tests and diagnostics).
  absl::StatusOr<std::size_t> JournalRows();

 private:
  SessionStore(std::string path, std::string id, const Options& options,
               std::unique_ptr<SqliteDb> db);
  absl::Status Configure();
  absl::Status WriteSnapshotRows(std::int64_t generation, const SessionSummary& summary,
                                 const PointSnapshot& points, bool one_transaction,
                                 const Interrupter* interrupter);
  absl::Status CheckWritable() const;
  // Deletes the snapshot rows of `generation`, a few per transaction.
  absl::Status DropGeneration(std::int64_t generation);
  using ReadColumn = std::function<absl::Status(std::string_view name, std::string* bytes)>;
  // The rest of Load under mu_: the columns (through `read_column`), the journal replay
  // above `snapshot_version`, the selections.
  absl::StatusOr<RecoveredSession> LoadLocked(RecoveredSession out, std::int64_t snapshot_version,
                                              const ReadColumn& read_column);
  static int OnWalCommit(void* self, sqlite3* db, const char* name, int pages);

  const std::string path_;
  const std::string id_;
  const Options options_;
  std::unique_ptr<SqliteDb> db_;  // the writer connection, under mu_
  std::mutex mu_;
  bool detached_ = false;      // under mu_
  std::mutex snapshot_mu_;     // one snapshot writer at a time
  std::mutex maintenance_mu_;  // the checkpoint connection
  std::unique_ptr<SqliteDb> maintenance_db_;
  std::atomic<bool> checkpoint_due_{false};
  std::atomic<bool> snapshot_pending_{false};
  std::atomic<bool> checkpoint_pending_{false};
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_SESSION_SESSION_STORE_H_
