#include "server/session/session_store.h"

#include <sqlite3.h>

#include <filesystem>
#include <system_error>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"
#include "server/session/delta_codec.h"
#include "server/session/sqlite_db.h"
#include "server/session/store_format.h"

namespace scanclean {

using store::Damaged;

namespace {

bool WalPresent(const std::string& path) {
  std::error_code ec;
  return std::filesystem::exists(path + "-wal", ec);
}

// What the meta row says, read on `db`.
absl::StatusOr<StoredSessionInfo> ReadMeta(SqliteDb& db, std::string_view id,
                                           std::int64_t* clean_close,
                                           std::int64_t* snapshot_version) {
  auto stmt = db.Prepare(
      "SELECT layout, id, name, created_unix_ms, version, points, bounds, schema, undo_depth, "
      "redo_depth, snapshot_version, clean_close FROM meta WHERE key=0");
  if (!stmt.ok()) return stmt.status();
  Statement q(*stmt);
  const int rc = q.Step();
  if (rc == SQLITE_DONE) return Damaged(id, "its meta row is missing");
  if (rc != SQLITE_ROW) return db.Error("reading the meta row");
  if (q.Int(0) != store::kSessionLayout) {
    return absl::FailedPreconditionError(absl::StrCat(
        "'", db.path(), "' has layout ", q.Int(0), ", this build reads ", store::kSessionLayout));
  }
  StoredSessionInfo info;
  SessionSummary& s = info.summary;
  s.id = std::string(q.Text(1));
  s.name = std::string(q.Text(2));
  if (s.id != id) {
    return Damaged(id, absl::StrCat("its file names session '", s.id, "'"));
  }
  info.created_unix_ms = q.Int(3);
  s.version = static_cast<std::uint64_t>(q.Int(4));
  s.points = static_cast<std::size_t>(q.Int(5));
  ByteReader schema(q.Blob(7));
  if (q.Int(4) < 0 || q.Int(5) < 0 || !store::DecodeBounds(q.Blob(6), &s.world_bounds) ||
      !store::DecodeSchema(schema, &s) || s.name.empty()) {
    return Damaged(id, "its meta row is malformed");
  }
  s.undo_depth = static_cast<std::size_t>(q.Int(8));
  s.redo_depth = static_cast<std::size_t>(q.Int(9));
  *snapshot_version = q.Int(10);
  *clean_close = q.Int(11);
  info.unclean = *clean_close == 0;
  return info;
}

// The journal above the snapshot must hold every version up to the meta row's; the message
// says how far the session can be brought.
absl::Status CheckJournalVersions(SqliteDb& db, std::string_view id, std::uint64_t version,
                                  std::int64_t snapshot_version) {
  auto stmt = db.Prepare("SELECT version FROM journal WHERE version > ? ORDER BY version");
  if (!stmt.ok()) return stmt.status();
  Statement q(*stmt);
  q.Bind(1, snapshot_version);
  auto expected = static_cast<std::uint64_t>(snapshot_version) + 1;
  int rc;
  while ((rc = q.Step()) == SQLITE_ROW) {
    const auto row = static_cast<std::uint64_t>(q.Int(0));
    if (row != expected) {
      return Damaged(id,
                     absl::StrCat("its journal jumps from version ", expected - 1, " to ", row,
                                  " (the session was at version ", version,
                                  "); the session cannot be brought past version ", expected - 1));
    }
    ++expected;
  }
  if (rc != SQLITE_DONE) return db.Error("reading the journal");
  if (expected - 1 != version) {
    return Damaged(id, absl::StrCat("its journal ends at version ", expected - 1,
                                    " but the session was at version ", version,
                                    "; the session cannot be brought past version ",
                                    std::min(expected - 1, version)));
  }
  return absl::OkStatus();
}

// Opens and checks the file: the header, the meta row and the journal. `*wal_missing` tells
// whether the file was closed uncleanly and its write-ahead log is gone.
absl::StatusOr<std::unique_ptr<SqliteDb>> OpenChecked(const std::string& path, std::string_view id,
                                                      StoredSessionInfo* info, bool check_log) {
  const DatabaseFileCheck file = CheckDatabaseFile(path);
  if (absl::IsNotFound(file.status)) return Damaged(id, "its file is missing");
  if (!file.status.ok()) return Damaged(id, std::string(file.status.message()));
  const bool wal = WalPresent(path);
  absl::StatusOr<std::unique_ptr<SqliteDb>> db = SqliteDb::Open(path, SqliteDb::Mode::kReadWrite);
  if (!db.ok()) return Damaged(id, std::string(db.status().message()));
  if (auto s = (*db)->Exec("PRAGMA journal_mode=WAL"); !s.ok()) {
    return Damaged(id, std::string(s.message()));
  }
  std::int64_t clean_close = 0;
  std::int64_t snapshot_version = 0;
  absl::StatusOr<StoredSessionInfo> meta = ReadMeta(**db, id, &clean_close, &snapshot_version);
  if (!meta.ok()) {
    return absl::IsDataLoss(meta.status()) ? meta.status()
                                           : Damaged(id, std::string(meta.status().message()));
  }
  if (check_log && clean_close == 0 && !wal) {
    return Damaged(id,
                   absl::StrCat("it was not closed cleanly and its write-ahead log ('", path,
                                "-wal') is missing: the file holds version ", meta->summary.version,
                                "; edits acknowledged after it are lost"));
  }
  if (auto s = CheckJournalVersions(**db, id, meta->summary.version, snapshot_version); !s.ok()) {
    return s;
  }
  *info = *std::move(meta);
  return db;
}

}  // namespace

SessionStore::SessionStore(std::string path, std::string id, const Options& options,
                           std::unique_ptr<SqliteDb> db)
    : path_(std::move(path)), id_(std::move(id)), options_(options), db_(std::move(db)) {}

SessionStore::~SessionStore() {
  std::lock_guard lock(mu_);
  {
    std::lock_guard maintenance(maintenance_mu_);
    maintenance_db_.reset();
  }
  if (db_ == nullptr) return;
  sqlite3_wal_hook(db_->get(), nullptr, nullptr);
  // Closing the last connection copies the log into the file and removes it.
  if (!detached_) db_->Exec("UPDATE meta SET clean_close=1 WHERE key=0").IgnoreError();
  db_.reset();
}

absl::Status SessionStore::Configure() {
  for (const char* pragma : {"PRAGMA journal_mode=WAL", "PRAGMA synchronous=NORMAL",
                             "PRAGMA wal_autocheckpoint=0", "PRAGMA journal_size_limit=67108864"}) {
    if (auto s = db_->Exec(pragma); !s.ok()) return s;
  }
  sqlite3_wal_hook(db_->get(), &SessionStore::OnWalCommit, this);
  return absl::OkStatus();
}

int SessionStore::OnWalCommit(void* self, sqlite3*, const char*, int pages) {
  auto* store = static_cast<SessionStore*>(self);
  if (pages >= store->options_.checkpoint_pages) store->checkpoint_due_.store(true);
  return SQLITE_OK;
}

absl::StatusOr<std::unique_ptr<SessionStore>> SessionStore::Create(const std::string& path,
                                                                   const SessionSummary& summary,
                                                                   std::int64_t created_unix_ms,
                                                                   const PointSnapshot& points,
                                                                   const Options& options) {
  if (options.snapshot_chunk_points == 0) {
    return absl::InvalidArgumentError("snapshot_chunk_points must be > 0");
  }
  std::error_code ec;
  if (std::filesystem::exists(path, ec)) {
    return absl::AlreadyExistsError(absl::StrCat("'", path, "' exists"));
  }
  absl::StatusOr<std::unique_ptr<SqliteDb>> db =
      SqliteDb::Open(path, SqliteDb::Mode::kReadWriteCreate);
  if (!db.ok()) return db.status();
  std::unique_ptr<SessionStore> store(new SessionStore(path, summary.id, options, *std::move(db)));
  if (auto s = store->Configure(); !s.ok()) return s;
  if (auto s = store->db_->Exec(store::kSessionTables); !s.ok()) return s;
  {
    Transaction txn(store->db_.get());
    if (!txn.began()) return store->db_->Error("beginning a transaction");
    auto stmt = store->db_->Prepare(
        "INSERT INTO meta(key, layout, id, name, created_unix_ms, version, points, bounds, "
        "schema, undo_depth, redo_depth, snapshot_version, snapshot_generation, journal_count, "
        "journal_bytes, clean_close) VALUES(0,?,?,?,?,?,?,?,?,0,0,?,1,0,0,0)");
    if (!stmt.ok()) return stmt.status();
    const std::string bounds = store::EncodeBounds(summary.world_bounds);
    const std::string schema = store::EncodeSchema(summary);
    {
      Statement q(*stmt);
      q.Bind(1, std::int64_t{store::kSessionLayout}).Bind(2, summary.id).Bind(3, summary.name);
      q.Bind(4, created_unix_ms).Bind(5, static_cast<std::int64_t>(summary.version));
      q.Bind(6, static_cast<std::int64_t>(summary.points)).BindBlob(7, bounds).BindBlob(8, schema);
      q.Bind(9, static_cast<std::int64_t>(summary.version));
      if (q.Step() != SQLITE_DONE) return store->db_->Error("writing the meta row");
    }
    if (auto s = store->WriteSnapshotRows(1, summary, points, /*one_transaction=*/true, nullptr);
        !s.ok()) {
      return s;
    }
    if (!txn.Commit()) return store->db_->Error("committing the new session");
  }
  // The file says "open" until it is closed cleanly; make that durable in the file itself,
  // so that a lost log after a crash is noticed.
  if (auto s = store->db_->Exec("PRAGMA wal_checkpoint(TRUNCATE)"); !s.ok()) return s;
  return store;
}

absl::StatusOr<std::unique_ptr<SessionStore>> SessionStore::Open(const std::string& path,
                                                                 std::string_view id,
                                                                 const Options& options,
                                                                 bool log_checked) {
  if (options.snapshot_chunk_points == 0) {
    return absl::InvalidArgumentError("snapshot_chunk_points must be > 0");
  }
  StoredSessionInfo info;
  absl::StatusOr<std::unique_ptr<SqliteDb>> db = OpenChecked(path, id, &info, !log_checked);
  if (!db.ok()) return db.status();
  std::unique_ptr<SessionStore> store(
      new SessionStore(path, std::string(id), options, *std::move(db)));
  if (auto s = store->Configure(); !s.ok()) return s;
  if (auto s = store->db_->Exec("UPDATE meta SET clean_close=0 WHERE key=0"); !s.ok()) return s;
  if (auto s = store->db_->Exec("PRAGMA wal_checkpoint(TRUNCATE)"); !s.ok()) return s;
  return store;
}

absl::StatusOr<StoredSessionInfo> SessionStore::Inspect(const std::string& path,
                                                        std::string_view id) {
  StoredSessionInfo info;
  absl::StatusOr<std::unique_ptr<SqliteDb>> db = OpenChecked(path, id, &info, true);
  if (!db.ok()) return db.status();
  return info;
}

absl::Status SessionStore::CheckWritable() const {
  if (detached_) {
    return absl::FailedPreconditionError(
        absl::StrCat("session '", id_, "' is being deleted: its store takes no writes"));
  }
  return absl::OkStatus();
}

void SessionStore::Detach() {
  std::lock_guard lock(mu_);
  detached_ = true;
}

absl::Status SessionStore::AppendDelta(const SessionSummary& after, const Delta& delta,
                                       std::string_view tool, std::string_view client,
                                       const HistoryChange& history, bool* snapshot_due) {
  const std::string data = EncodeDelta(delta);
  std::lock_guard lock(mu_);
  if (auto s = CheckWritable(); !s.ok()) return s;
  Transaction txn(db_.get());
  if (!txn.began()) return db_->Error("beginning a transaction");
  if (history.clear_redo) {
    if (auto s = db_->Exec("UPDATE journal SET stack=0 WHERE stack=2"); !s.ok()) return s;
  }
  if (!history.unstacked.empty()) {
    auto stmt = db_->Prepare("UPDATE journal SET stack=0 WHERE version=?");
    if (!stmt.ok()) return stmt.status();
    for (std::uint64_t v : history.unstacked) {
      Statement q(*stmt);
      q.Bind(1, static_cast<std::int64_t>(v));
      if (q.Step() != SQLITE_DONE) return db_->Error("updating the history");
    }
  }
  {
    auto stmt = db_->Prepare(
        "INSERT INTO journal(version, tool, client, stack, data, checksum) VALUES(?,?,?,?,?,?)");
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    q.Bind(1, static_cast<std::int64_t>(delta.version)).Bind(2, tool).Bind(3, client);
    q.Bind(4, static_cast<std::int64_t>(history.stack)).BindBlob(5, data);
    q.Bind(6, static_cast<std::int64_t>(Checksum(data)));
    if (q.Step() != SQLITE_DONE) return db_->Error("journaling a delta");
  }
  {
    auto stmt = db_->Prepare(
        "UPDATE meta SET version=?, points=?, bounds=?, schema=?, undo_depth=?, redo_depth=?, "
        "journal_count=journal_count+1, journal_bytes=journal_bytes+? "
        "WHERE key=0 AND version=? RETURNING journal_count, journal_bytes");
    if (!stmt.ok()) return stmt.status();
    const std::string bounds = store::EncodeBounds(after.world_bounds);
    const std::string schema = store::EncodeSchema(after);
    Statement q(*stmt);
    q.Bind(1, static_cast<std::int64_t>(after.version))
        .Bind(2, static_cast<std::int64_t>(after.points));
    q.BindBlob(3, bounds).BindBlob(4, schema);
    q.Bind(5, static_cast<std::int64_t>(after.undo_depth))
        .Bind(6, static_cast<std::int64_t>(after.redo_depth));
    q.Bind(7, static_cast<std::int64_t>(data.size()));
    q.Bind(8, static_cast<std::int64_t>(delta.version - 1));
    const int rc = q.Step();
    if (rc == SQLITE_DONE) {
      return absl::FailedPreconditionError(
          absl::StrCat("session '", id_, "' is not at version ", delta.version - 1,
                       " in its store (changed by another process?)"));
    }
    if (rc != SQLITE_ROW) return db_->Error("updating the meta row");
    const auto count = static_cast<std::size_t>(q.Int(0));
    const auto bytes = static_cast<std::size_t>(q.Int(1));
    if (snapshot_due != nullptr) {
      *snapshot_due =
          count >= options_.snapshot_every_deltas || bytes >= options_.snapshot_every_bytes;
    }
    while (q.Step() == SQLITE_ROW) {
    }
  }
  if (!txn.Commit()) return db_->Error("committing a delta");
  return absl::OkStatus();
}

absl::Status SessionStore::UnstackHistory(std::span<const std::uint64_t> versions) {
  std::lock_guard lock(mu_);
  if (auto s = CheckWritable(); !s.ok()) return s;
  Transaction txn(db_.get());
  if (!txn.began()) return db_->Error("beginning a transaction");
  auto stmt = db_->Prepare("UPDATE journal SET stack=0 WHERE version=?");
  if (!stmt.ok()) return stmt.status();
  for (std::uint64_t v : versions) {
    Statement q(*stmt);
    q.Bind(1, static_cast<std::int64_t>(v));
    if (q.Step() != SQLITE_DONE) return db_->Error("updating the history");
  }
  if (!txn.Commit()) return db_->Error("committing a history update");
  return absl::OkStatus();
}

absl::Status SessionStore::SaveSelection(std::string_view client, const Selection& selection) {
  const std::span<const PointId> ids = selection.ids();
  std::string data;
  AppendBytes(ids.data(), ids.size() * sizeof(PointId), &data);
  std::lock_guard lock(mu_);
  if (auto s = CheckWritable(); !s.ok()) return s;
  auto stmt =
      db_->Prepare("INSERT OR REPLACE INTO selections(client, ids, checksum) VALUES(?,?,?)");
  if (!stmt.ok()) return stmt.status();
  Statement q(*stmt);
  q.Bind(1, client).BindBlob(2, data);
  q.Bind(3, static_cast<std::int64_t>(Checksum(data)));
  if (q.Step() != SQLITE_DONE) return db_->Error("saving a selection");
  return absl::OkStatus();
}

absl::StatusOr<std::size_t> SessionStore::JournalRows() {
  std::lock_guard lock(mu_);
  auto stmt = db_->Prepare("SELECT COUNT(*) FROM journal");
  if (!stmt.ok()) return stmt.status();
  Statement q(*stmt);
  if (q.Step() != SQLITE_ROW) return db_->Error("counting journal rows");
  return static_cast<std::size_t>(q.Int(0));
}

absl::Status SessionStore::Checkpoint() {
  std::lock_guard lock(maintenance_mu_);
  if (maintenance_db_ == nullptr) {
    absl::StatusOr<std::unique_ptr<SqliteDb>> db =
        SqliteDb::Open(path_, SqliteDb::Mode::kReadWrite);
    if (!db.ok()) return db.status();
    maintenance_db_ = *std::move(db);
  }
  checkpoint_due_.store(false);
  int log_frames = 0;
  int copied = 0;
  if (sqlite3_wal_checkpoint_v2(maintenance_db_->get(), "main", SQLITE_CHECKPOINT_PASSIVE,
                                &log_frames, &copied) != SQLITE_OK) {
    return maintenance_db_->Error("checkpointing");
  }
  return absl::OkStatus();
}

absl::Status SessionStore::BackupFile(const std::string& path, const std::string& dest) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) {
    return absl::NotFoundError(absl::StrCat("'", path, "' does not exist"));
  }
  if (auto s = BackupDatabase(path, dest); !s.ok()) return s;
  absl::StatusOr<std::unique_ptr<SqliteDb>> copy = SqliteDb::Open(dest, SqliteDb::Mode::kReadWrite);
  if (!copy.ok()) return copy.status();
  return (*copy)->Exec("UPDATE meta SET clean_close=1 WHERE key=0");
}

}  // namespace scanclean
