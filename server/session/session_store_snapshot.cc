// SessionStore: writing snapshots beside the current one, and recovering a session.
#include <sqlite3.h>

#include <algorithm>
#include <cstring>
#include <optional>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"
#include "server/session/delta_codec.h"
#include "server/session/session_store.h"
#include "server/session/sqlite_db.h"
#include "server/session/store_format.h"

namespace scanclean {

using store::Damaged;

namespace {

// The live slots of `points` in slot order, `chunk_points` at a time.
class LiveRuns {
 public:
  LiveRuns(const PointSnapshot& points, std::size_t chunk_points)
      : points_(points), chunk_points_(chunk_points) {}
  // The next run of live slots (empty at the end).
  std::vector<Slot> Next() {
    std::vector<Slot> run;
    run.reserve(std::min(chunk_points_, points_.size()));
    while (next_ < points_.slot_count() && run.size() < chunk_points_) {
      if (points_.is_live(next_)) run.push_back(next_);
      ++next_;
    }
    return run;
  }

 private:
  const PointSnapshot& points_;
  const std::size_t chunk_points_;
  Slot next_ = 0;
};

// Column `name` of the slots in `run`, packed little-endian.
template <typename Get>
std::string PackColumn(const PointSnapshot& points, const std::vector<Slot>& run, Get get) {
  std::string out;
  for (Slot s : run) {
    const PointSnapshot::ChunkView view = points.chunk(s / PointSnapshot::kChunkSlots);
    AppendValue(get(view, s % PointSnapshot::kChunkSlots), &out);
  }
  return out;
}

}  // namespace

absl::Status SessionStore::WriteSnapshotRows(std::int64_t generation, const SessionSummary& summary,
                                             const PointSnapshot& points, bool one_transaction,
                                             const Interrupter* interrupter) {
  const auto version = static_cast<std::int64_t>(summary.version);
  // One row; in its own transaction unless the caller holds one (and mu_).
  auto put = [&](std::string_view column, std::int64_t chunk,
                 std::string_view data) -> absl::Status {
    std::unique_lock<std::mutex> lock(mu_, std::defer_lock);
    std::optional<Transaction> txn;
    if (!one_transaction) {
      if (WasCancelled(interrupter)) return absl::CancelledError("snapshot: cancelled");
      lock.lock();
      if (auto s = CheckWritable(); !s.ok()) return s;
      txn.emplace(db_.get());
      if (!txn->began()) return db_->Error("beginning a transaction");
    }
    auto stmt = db_->Prepare(
        "INSERT OR REPLACE INTO snapshots(generation, version, column_name, chunk, data, "
        "checksum) VALUES(?,?,?,?,?,?)");
    if (!stmt.ok()) return stmt.status();
    {
      Statement q(*stmt);
      q.Bind(1, generation).Bind(2, version).Bind(3, column).Bind(4, chunk).BindBlob(5, data);
      q.Bind(6, static_cast<std::int64_t>(Checksum(data)));
      if (q.Step() != SQLITE_DONE) {
        return db_->Error(absl::StrCat("writing snapshot column ", AbslView(column)));
      }
    }
    if (txn.has_value()) {
      if (!txn->Commit()) return db_->Error("committing a snapshot chunk");
      txn.reset();
      lock.unlock();
      if (options_.after_snapshot_row) options_.after_snapshot_row();
    }
    return absl::OkStatus();
  };
  if (auto s = put("meta", 0, store::EncodeSnapshotMeta(points)); !s.ok()) return s;
  LiveRuns runs(points, options_.snapshot_chunk_points);
  using View = PointSnapshot::ChunkView;
  for (std::int64_t chunk = 0;; ++chunk) {
    const std::vector<Slot> run = runs.Next();
    if (run.empty()) break;
    auto column = [&](std::string_view name, auto get) {
      return put(name, chunk, PackColumn(points, run, get));
    };
    if (auto s = column("ids", [](const View& v, std::size_t i) { return v.id(i); }); !s.ok()) {
      return s;
    }
    if (auto s = column("positions", [](const View& v, std::size_t i) { return v.positions()[i]; });
        !s.ok()) {
      return s;
    }
    if (points.has_normals()) {
      if (auto s = column("normals", [](const View& v, std::size_t i) { return v.normals()[i]; });
          !s.ok()) {
        return s;
      }
    }
    if (points.has_colors()) {
      if (auto s = column("colors", [](const View& v, std::size_t i) { return v.colors()[i]; });
          !s.ok()) {
        return s;
      }
    }
    if (points.has_radii()) {
      if (auto s = column("radii", [](const View& v, std::size_t i) { return v.radii()[i]; });
          !s.ok()) {
        return s;
      }
    }
    for (std::size_t a = 0; a < points.attributes().size(); ++a) {
      const int index = static_cast<int>(a);
      if (auto s = column(absl::StrCat("attr.", a),
                          [index](const View& v, std::size_t i) { return v.attribute(index)[i]; });
          !s.ok()) {
        return s;
      }
    }
  }
  return absl::OkStatus();
}

absl::Status SessionStore::WriteSnapshot(const SessionSummary& summary, const PointSnapshot& points,
                                         const Interrupter* interrupter) {
  std::lock_guard snapshot_lock(snapshot_mu_);
  std::int64_t current = 0;
  {
    std::lock_guard lock(mu_);
    if (auto s = CheckWritable(); !s.ok()) return s;
    auto stmt = db_->Prepare("SELECT snapshot_generation FROM meta WHERE key=0");
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    if (q.Step() != SQLITE_ROW) return db_->Error("reading the snapshot generation");
    current = q.Int(0);
    // Rows of an earlier attempt that never switched over.
    if (auto s = db_->Exec(absl::StrCat("DELETE FROM snapshots WHERE generation<>", current));
        !s.ok()) {
      return s;
    }
  }
  const std::int64_t next = current + 1;
  if (auto s = WriteSnapshotRows(next, summary, points, /*one_transaction=*/false, interrupter);
      !s.ok()) {
    return s;
  }
  std::lock_guard lock(mu_);
  if (auto s = CheckWritable(); !s.ok()) return s;
  Transaction txn(db_.get());
  if (!txn.began()) return db_->Error("beginning a transaction");
  const auto version = static_cast<std::int64_t>(summary.version);
  const std::string switch_sql = absl::StrCat(
      "UPDATE meta SET snapshot_version=", version, ", snapshot_generation=", next,
      ", journal_count=(SELECT COUNT(*) FROM journal WHERE version>", version,
      "), journal_bytes=(SELECT COALESCE(SUM(LENGTH(data)),0) FROM journal WHERE version>", version,
      ") WHERE key=0;", "DELETE FROM journal WHERE version<=", version, " AND stack=0;",
      "DELETE FROM snapshots WHERE generation=", current, ";");
  if (auto s = db_->Exec(switch_sql); !s.ok()) return s;
  if (!txn.Commit()) return db_->Error("switching to the new snapshot");
  return absl::OkStatus();
}

absl::StatusOr<RecoveredSession> SessionStore::Load() {
  std::lock_guard lock(mu_);
  RecoveredSession out;
  std::int64_t snapshot_version = 0;
  std::int64_t generation = 0;
  {
    auto stmt = db_->Prepare(
        "SELECT id, name, version, undo_depth, redo_depth, snapshot_version, "
        "snapshot_generation FROM meta WHERE key=0");
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    if (q.Step() != SQLITE_ROW) return Damaged(id_, "its meta row is missing");
    out.summary.id = std::string(q.Text(0));
    out.summary.name = std::string(q.Text(1));
    out.summary.version = static_cast<std::uint64_t>(q.Int(2));
    snapshot_version = q.Int(5);
    generation = q.Int(6);
  }
  auto chunks = db_->Prepare(
      "SELECT chunk, data, checksum, version FROM snapshots WHERE generation=? AND "
      "column_name=? ORDER BY chunk");
  if (!chunks.ok()) return chunks.status();
  // Reads every chunk of a column, checking checksums and the chunk sequence.
  auto read_column = [&](std::string_view name, std::string* bytes) -> absl::Status {
    Statement q(*chunks);
    q.Bind(1, generation).Bind(2, name);
    bytes->clear();
    std::int64_t expected_chunk = 0;
    int rc;
    while ((rc = q.Step()) == SQLITE_ROW) {
      const std::string_view data = q.Blob(1);
      if (q.Int(0) != expected_chunk || q.Int(3) != snapshot_version) {
        return Damaged(id_, absl::StrCat("snapshot column '", AbslView(name), "' is missing chunk ",
                                         expected_chunk));
      }
      if (static_cast<std::uint64_t>(q.Int(2)) != Checksum(data)) {
        return Damaged(id_, absl::StrCat("snapshot column '", AbslView(name), "' chunk ",
                                         expected_chunk, " fails its checksum"));
      }
      bytes->append(data.data(), data.size());
      ++expected_chunk;
    }
    if (rc != SQLITE_DONE) return db_->Error("reading a snapshot");
    return absl::OkStatus();
  };
  return LoadLocked(std::move(out), snapshot_version, read_column);
}

}  // namespace scanclean
