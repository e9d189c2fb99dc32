#include "server/session/session_store.h"

#include <sqlite3.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"
#include "server/session/delta_codec.h"

namespace scanclean {
namespace {

constexpr int kSchemaVersion = 1;

constexpr const char* kCreateTables = R"sql(
CREATE TABLE IF NOT EXISTS store_meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS sessions(
  id TEXT PRIMARY KEY,
  name TEXT NOT NULL UNIQUE,
  created_unix_ms INTEGER NOT NULL,
  version INTEGER NOT NULL,
  points INTEGER NOT NULL,
  bounds BLOB NOT NULL,
  schema BLOB NOT NULL,
  undo_depth INTEGER NOT NULL DEFAULT 0,
  redo_depth INTEGER NOT NULL DEFAULT 0,
  snapshot_version INTEGER NOT NULL,
  journal_count INTEGER NOT NULL DEFAULT 0,
  journal_bytes INTEGER NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS snapshots(
  session_id TEXT NOT NULL,
  version INTEGER NOT NULL,
  column_name TEXT NOT NULL,
  chunk INTEGER NOT NULL,
  data BLOB NOT NULL,
  checksum INTEGER NOT NULL,
  PRIMARY KEY(session_id, column_name, chunk));
CREATE TABLE IF NOT EXISTS journal(
  session_id TEXT NOT NULL,
  version INTEGER NOT NULL,
  tool TEXT NOT NULL,
  client TEXT NOT NULL,
  stack INTEGER NOT NULL,
  data BLOB NOT NULL,
  checksum INTEGER NOT NULL,
  PRIMARY KEY(session_id, version));
CREATE TABLE IF NOT EXISTS selections(
  session_id TEXT NOT NULL,
  client TEXT NOT NULL,
  ids BLOB NOT NULL,
  checksum INTEGER NOT NULL,
  PRIMARY KEY(session_id, client));
)sql";

// Schema flags stored in the catalog and the snapshot meta row.
enum SchemaFlags : std::uint8_t { kNormals = 1, kColors = 2, kRadii = 4 };

std::string EncodeSchema(const SessionSummary& s) {
  std::string out;
  const std::uint8_t flags =
      (s.has_normals ? kNormals : 0) | (s.has_colors ? kColors : 0) | (s.has_radii ? kRadii : 0);
  AppendValue(flags, &out);
  AppendValue(static_cast<std::uint32_t>(s.attributes.size()), &out);
  for (const AttributeSpec& a : s.attributes) {
    AppendString(a.name, &out);
    AppendValue(static_cast<std::uint8_t>(a.type), &out);
  }
  return out;
}

bool DecodeSchema(ByteReader& reader, SessionSummary* s) {
  std::uint8_t flags = 0;
  std::uint32_t count = 0;
  if (!reader.ReadValue(&flags) || !reader.ReadValue(&count) || count > 4096) return false;
  s->has_normals = flags & kNormals;
  s->has_colors = flags & kColors;
  s->has_radii = flags & kRadii;
  s->attributes.clear();
  for (std::uint32_t i = 0; i < count; ++i) {
    AttributeSpec spec;
    std::uint8_t type = 0;
    if (!reader.ReadString(&spec.name) || !reader.ReadValue(&type) ||
        type > static_cast<std::uint8_t>(ScalarType::kFloat64)) {
      return false;
    }
    spec.type = static_cast<ScalarType>(type);
    s->attributes.push_back(std::move(spec));
  }
  return true;
}

std::string EncodeBounds(const Eigen::AlignedBox3d& box) {
  std::string out;
  AppendBytes(box.min().data(), 3 * sizeof(double), &out);
  AppendBytes(box.max().data(), 3 * sizeof(double), &out);
  return out;
}

bool DecodeBounds(std::string_view bytes, Eigen::AlignedBox3d* box) {
  ByteReader reader(bytes);
  Eigen::Vector3d lo;
  Eigen::Vector3d hi;
  if (!reader.Read(lo.data(), 3 * sizeof(double)) || !reader.Read(hi.data(), 3 * sizeof(double))) {
    return false;
  }
  *box = Eigen::AlignedBox3d(lo, hi);
  return true;
}

SessionSummary SummaryOfPoints(const SessionSummary& base, const PointSet& points) {
  SessionSummary s = base;
  s.has_normals = points.has_normals();
  s.has_colors = points.has_colors();
  s.has_radii = points.has_radii();
  s.attributes = points.attributes();
  return s;
}

std::int64_t NowUnixMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

std::string_view ColumnText(sqlite3_stmt* stmt, int col) {
  const auto* text = reinterpret_cast<const char*>(sqlite3_column_text(stmt, col));
  return text == nullptr ? std::string_view()
                         : std::string_view(text, sqlite3_column_bytes(stmt, col));
}

std::string_view ColumnBlob(sqlite3_stmt* stmt, int col) {
  const auto* blob = static_cast<const char*>(sqlite3_column_blob(stmt, col));
  return blob == nullptr ? std::string_view()
                         : std::string_view(blob, sqlite3_column_bytes(stmt, col));
}

}  // namespace

// A prepared statement in use: binds parameters and resets on scope exit.
class SessionStore::Statement {
 public:
  explicit Statement(sqlite3_stmt* stmt) : stmt_(stmt) {}
  ~Statement() {
    sqlite3_reset(stmt_);
    sqlite3_clear_bindings(stmt_);
  }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  Statement& Bind(int i, std::string_view text) {
    sqlite3_bind_text(stmt_, i, text.data(), static_cast<int>(text.size()), SQLITE_TRANSIENT);
    return *this;
  }
  Statement& BindBlob(int i, std::string_view blob) {
    // SQLITE_STATIC: the caller keeps `blob` alive until the statement has been stepped.
    sqlite3_bind_blob64(stmt_, i, blob.data(), blob.size(), SQLITE_STATIC);
    return *this;
  }
  Statement& Bind(int i, std::int64_t value) {
    sqlite3_bind_int64(stmt_, i, value);
    return *this;
  }
  // SQLITE_ROW, SQLITE_DONE or an error code.
  int Step() { return sqlite3_step(stmt_); }
  sqlite3_stmt* get() const { return stmt_; }

 private:
  sqlite3_stmt* stmt_;
};

namespace {

// BEGIN IMMEDIATE ... COMMIT; rolls back unless committed.
class Transaction {
 public:
  explicit Transaction(sqlite3* db) : db_(db) {
    ok_ = sqlite3_exec(db_, "BEGIN IMMEDIATE", nullptr, nullptr, nullptr) == SQLITE_OK;
  }
  ~Transaction() {
    if (ok_ && !done_) sqlite3_exec(db_, "ROLLBACK", nullptr, nullptr, nullptr);
  }
  bool began() const { return ok_; }
  bool Commit() {
    done_ = sqlite3_exec(db_, "COMMIT", nullptr, nullptr, nullptr) == SQLITE_OK;
    return done_;
  }

 private:
  sqlite3* db_;
  bool ok_ = false;
  bool done_ = false;
};

}  // namespace

SessionStore::SessionStore(std::string path, const Options& options, sqlite3* db)
    : path_(std::move(path)), options_(options), db_(db) {}

SessionStore::~SessionStore() {
  for (auto& [sql, stmt] : statements_) sqlite3_finalize(stmt);
  if (db_ != nullptr) sqlite3_close(db_);
}

absl::StatusOr<std::unique_ptr<SessionStore>> SessionStore::Open(const std::string& path) {
  return Open(path, Options{});
}

absl::StatusOr<std::unique_ptr<SessionStore>> SessionStore::Open(const std::string& path,
                                                                 const Options& options) {
  if (options.snapshot_chunk_points == 0) {
    return absl::InvalidArgumentError("snapshot_chunk_points must be > 0");
  }
  sqlite3* db = nullptr;
  const int rc = sqlite3_open_v2(
      path.c_str(), &db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX, nullptr);
  if (rc != SQLITE_OK) {
    std::string message = db != nullptr ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
    if (db != nullptr) sqlite3_close(db);
    return absl::UnavailableError(
        absl::StrCat("cannot open the session store '", path, "': ", message));
  }
  std::unique_ptr<SessionStore> store(new SessionStore(path, options, db));
  sqlite3_busy_timeout(db, 10000);
  if (auto s = store->Exec("PRAGMA journal_mode=WAL"); !s.ok()) return s;
  if (auto s = store->Exec("PRAGMA synchronous=NORMAL"); !s.ok()) return s;
  if (auto s = store->Exec(kCreateTables); !s.ok()) return s;
  // Record (or check) the layout version of the database.
  auto stmt = store->Prepare("SELECT value FROM store_meta WHERE key='schema_version'");
  if (!stmt.ok()) return stmt.status();
  {
    Statement q(*stmt);
    const int step = q.Step();
    if (step == SQLITE_ROW) {
      const std::string value(ColumnText(q.get(), 0));
      if (value != std::to_string(kSchemaVersion)) {
        return absl::FailedPreconditionError(absl::StrCat("session store '", path,
                                                          "' has layout version ", value,
                                                          ", this build reads ", kSchemaVersion));
      }
    } else if (step != SQLITE_DONE) {
      return store->Error("reading the store layout version");
    }
  }
  if (auto s =
          store->Exec(absl::StrCat("INSERT OR IGNORE INTO store_meta VALUES('schema_version','",
                                   kSchemaVersion, "')")
                          .c_str());
      !s.ok()) {
    return s;
  }
  return store;
}

absl::Status SessionStore::Error(std::string_view what) const {
  return absl::InternalError(
      absl::StrCat("session store: ", AbslView(what), ": ", sqlite3_errmsg(db_)));
}

absl::Status SessionStore::Exec(const char* sql) {
  char* message = nullptr;
  if (sqlite3_exec(db_, sql, nullptr, nullptr, &message) != SQLITE_OK) {
    std::string text = message != nullptr ? message : "unknown error";
    sqlite3_free(message);
    return absl::InternalError(absl::StrCat("session store: ", text));
  }
  return absl::OkStatus();
}

absl::StatusOr<sqlite3_stmt*> SessionStore::Prepare(const char* sql) {
  auto it = statements_.find(std::string_view(sql));
  if (it != statements_.end()) return it->second;
  sqlite3_stmt* stmt = nullptr;
  if (sqlite3_prepare_v2(db_, sql, -1, &stmt, nullptr) != SQLITE_OK) {
    return Error(absl::StrCat("preparing '", sql, "'"));
  }
  statements_.emplace(sql, stmt);
  return stmt;
}

namespace {

constexpr const char* kSelectCatalog =
    "SELECT id, name, version, points, bounds, schema, undo_depth, redo_depth FROM sessions";

absl::StatusOr<SessionSummary> ReadCatalogRow(sqlite3_stmt* stmt) {
  SessionSummary s;
  s.id = std::string(ColumnText(stmt, 0));
  s.name = std::string(ColumnText(stmt, 1));
  s.version = static_cast<std::uint64_t>(sqlite3_column_int64(stmt, 2));
  s.points = static_cast<std::size_t>(sqlite3_column_int64(stmt, 3));
  ByteReader schema(ColumnBlob(stmt, 5));
  if (!DecodeBounds(ColumnBlob(stmt, 4), &s.world_bounds) || !DecodeSchema(schema, &s)) {
    return absl::DataLossError(
        absl::StrCat("session store: catalog row of session '", s.id, "' is malformed"));
  }
  s.undo_depth = static_cast<std::size_t>(sqlite3_column_int64(stmt, 6));
  s.redo_depth = static_cast<std::size_t>(sqlite3_column_int64(stmt, 7));
  return s;
}

}  // namespace

absl::StatusOr<std::vector<SessionSummary>> SessionStore::ListSessions() {
  std::lock_guard lock(mu_);
  static const std::string sql = absl::StrCat(kSelectCatalog, " ORDER BY created_unix_ms, id");
  auto stmt = Prepare(sql.c_str());
  if (!stmt.ok()) return stmt.status();
  Statement q(*stmt);
  std::vector<SessionSummary> out;
  int rc;
  while ((rc = q.Step()) == SQLITE_ROW) {
    auto row = ReadCatalogRow(q.get());
    if (!row.ok()) return row.status();
    out.push_back(*std::move(row));
  }
  if (rc != SQLITE_DONE) return Error("listing sessions");
  return out;
}

absl::StatusOr<SessionSummary> SessionStore::FindSessionLocked(std::string_view id_or_name) {
  static const std::string sql =
      absl::StrCat(kSelectCatalog, " WHERE id=?1 OR name=?1 ORDER BY id=?1 DESC LIMIT 1");
  auto stmt = Prepare(sql.c_str());
  if (!stmt.ok()) return stmt.status();
  Statement q(*stmt);
  q.Bind(1, id_or_name);
  const int rc = q.Step();
  if (rc == SQLITE_DONE) {
    return absl::NotFoundError(absl::StrCat("no session '", AbslView(id_or_name), "'"));
  }
  if (rc != SQLITE_ROW) return Error("looking up a session");
  return ReadCatalogRow(q.get());
}

absl::StatusOr<SessionSummary> SessionStore::FindSession(std::string_view id_or_name) {
  std::lock_guard lock(mu_);
  return FindSessionLocked(id_or_name);
}

absl::Status SessionStore::CreateSession(const SessionSummary& summary, const PointSet& points) {
  std::lock_guard lock(mu_);
  Transaction txn(db_);
  if (!txn.began()) return Error("beginning a transaction");
  auto stmt = Prepare(
      "INSERT INTO sessions(id, name, created_unix_ms, version, points, bounds, schema, "
      "snapshot_version) VALUES(?,?,?,?,?,?,?,?)");
  if (!stmt.ok()) return stmt.status();
  {
    const SessionSummary s = SummaryOfPoints(summary, points);
    const std::string bounds = EncodeBounds(s.world_bounds);
    const std::string schema = EncodeSchema(s);
    Statement q(*stmt);
    q.Bind(1, s.id).Bind(2, s.name).Bind(3, NowUnixMs());
    q.Bind(4, static_cast<std::int64_t>(s.version))
        .Bind(5, static_cast<std::int64_t>(points.size()));
    q.BindBlob(6, bounds).BindBlob(7, schema).Bind(8, static_cast<std::int64_t>(s.version));
    const int rc = q.Step();
    if ((rc & 0xff) == SQLITE_CONSTRAINT) {
      return absl::AlreadyExistsError(
          absl::StrCat("a session named '", s.name, "' (or with id '", s.id, "') exists"));
    }
    if (rc != SQLITE_DONE) return Error("creating a session");
  }
  if (auto s = WriteSnapshotLocked(summary, points); !s.ok()) return s;
  if (!txn.Commit()) return Error("committing a new session");
  return absl::OkStatus();
}

absl::Status SessionStore::DeleteSession(std::string_view id) {
  std::lock_guard lock(mu_);
  Transaction txn(db_);
  if (!txn.began()) return Error("beginning a transaction");
  int deleted = 0;
  for (const char* sql :
       {"DELETE FROM sessions WHERE id=?", "DELETE FROM snapshots WHERE session_id=?",
        "DELETE FROM journal WHERE session_id=?", "DELETE FROM selections WHERE session_id=?"}) {
    auto stmt = Prepare(sql);
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    q.Bind(1, id);
    if (q.Step() != SQLITE_DONE) return Error("deleting a session");
    if (deleted == 0) deleted = sqlite3_changes(db_) > 0 ? 1 : -1;
  }
  if (deleted < 0) return absl::NotFoundError(absl::StrCat("no session '", AbslView(id), "'"));
  if (!txn.Commit()) return Error("committing a deletion");
  return absl::OkStatus();
}

absl::Status SessionStore::AppendDelta(const SessionSummary& after, const Delta& delta,
                                       std::string_view tool, std::string_view client,
                                       const HistoryChange& history, bool* snapshot_due) {
  std::lock_guard lock(mu_);
  const std::string data = EncodeDelta(delta);
  Transaction txn(db_);
  if (!txn.began()) return Error("beginning a transaction");
  if (history.clear_redo) {
    auto stmt = Prepare("UPDATE journal SET stack=0 WHERE session_id=? AND stack=2");
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    q.Bind(1, after.id);
    if (q.Step() != SQLITE_DONE) return Error("clearing the redo stack");
  }
  if (!history.unstacked.empty()) {
    auto stmt = Prepare("UPDATE journal SET stack=0 WHERE session_id=? AND version=?");
    if (!stmt.ok()) return stmt.status();
    for (std::uint64_t v : history.unstacked) {
      Statement q(*stmt);
      q.Bind(1, after.id).Bind(2, static_cast<std::int64_t>(v));
      if (q.Step() != SQLITE_DONE) return Error("updating the history");
    }
  }
  {
    auto stmt = Prepare(
        "INSERT INTO journal(session_id, version, tool, client, stack, data, checksum) "
        "VALUES(?,?,?,?,?,?,?)");
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    q.Bind(1, after.id).Bind(2, static_cast<std::int64_t>(delta.version)).Bind(3, tool);
    q.Bind(4, client).Bind(5, static_cast<std::int64_t>(history.stack)).BindBlob(6, data);
    q.Bind(7, static_cast<std::int64_t>(Checksum(data)));
    if (q.Step() != SQLITE_DONE) return Error("journaling a delta");
  }
  {
    auto stmt = Prepare(
        "UPDATE sessions SET version=?, points=?, bounds=?, schema=?, undo_depth=?, "
        "redo_depth=?, journal_count=journal_count+1, journal_bytes=journal_bytes+? "
        "WHERE id=? AND version=? RETURNING journal_count, journal_bytes");
    if (!stmt.ok()) return stmt.status();
    const std::string bounds = EncodeBounds(after.world_bounds);
    const std::string schema = EncodeSchema(after);
    Statement q(*stmt);
    q.Bind(1, static_cast<std::int64_t>(after.version))
        .Bind(2, static_cast<std::int64_t>(after.points));
    q.BindBlob(3, bounds).BindBlob(4, schema);
    q.Bind(5, static_cast<std::int64_t>(after.undo_depth))
        .Bind(6, static_cast<std::int64_t>(after.redo_depth));
    q.Bind(7, static_cast<std::int64_t>(data.size())).Bind(8, after.id);
    q.Bind(9, static_cast<std::int64_t>(delta.version - 1));
    const int rc = q.Step();
    if (rc == SQLITE_DONE) {
      return absl::FailedPreconditionError(
          absl::StrCat("session '", after.id, "' is not at version ", delta.version - 1,
                       " in the store (deleted, or changed by another process)"));
    }
    if (rc != SQLITE_ROW) return Error("updating the catalog");
    const auto count = static_cast<std::size_t>(sqlite3_column_int64(q.get(), 0));
    const auto bytes = static_cast<std::size_t>(sqlite3_column_int64(q.get(), 1));
    if (snapshot_due != nullptr) {
      *snapshot_due =
          count >= options_.snapshot_every_deltas || bytes >= options_.snapshot_every_bytes;
    }
    // Finish the statement so the transaction can commit.
    while (q.Step() == SQLITE_ROW) {
    }
  }
  if (!txn.Commit()) return Error("committing a delta");
  return absl::OkStatus();
}

absl::Status SessionStore::UnstackHistory(std::string_view session_id,
                                          std::span<const std::uint64_t> versions) {
  std::lock_guard lock(mu_);
  Transaction txn(db_);
  if (!txn.began()) return Error("beginning a transaction");
  auto stmt = Prepare("UPDATE journal SET stack=0 WHERE session_id=? AND version=?");
  if (!stmt.ok()) return stmt.status();
  for (std::uint64_t v : versions) {
    Statement q(*stmt);
    q.Bind(1, session_id).Bind(2, static_cast<std::int64_t>(v));
    if (q.Step() != SQLITE_DONE) return Error("updating the history");
  }
  if (!txn.Commit()) return Error("committing a history update");
  return absl::OkStatus();
}

absl::Status SessionStore::WriteSnapshot(const SessionSummary& summary, const PointSet& points) {
  std::lock_guard lock(mu_);
  Transaction txn(db_);
  if (!txn.began()) return Error("beginning a transaction");
  if (auto s = WriteSnapshotLocked(summary, points); !s.ok()) return s;
  if (!txn.Commit()) return Error("committing a snapshot");
  return absl::OkStatus();
}

absl::Status SessionStore::WriteSnapshotLocked(const SessionSummary& summary,
                                               const PointSet& points) {
  const std::string& id = summary.id;
  const auto version = static_cast<std::int64_t>(summary.version);
  {
    auto stmt = Prepare("DELETE FROM snapshots WHERE session_id=?");
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    q.Bind(1, id);
    if (q.Step() != SQLITE_DONE) return Error("dropping the old snapshot");
  }
  auto insert = Prepare(
      "INSERT INTO snapshots(session_id, version, column_name, chunk, data, checksum) "
      "VALUES(?,?,?,?,?,?)");
  if (!insert.ok()) return insert.status();
  auto put = [&](std::string_view column, std::int64_t chunk,
                 std::string_view data) -> absl::Status {
    Statement q(*insert);
    q.Bind(1, id).Bind(2, version).Bind(3, column).Bind(4, chunk).BindBlob(5, data);
    q.Bind(6, static_cast<std::int64_t>(Checksum(data)));
    if (q.Step() != SQLITE_DONE)
      return Error(absl::StrCat("writing snapshot column ", AbslView(column)));
    return absl::OkStatus();
  };

  // Meta row: frame, schema, id counter, count and metadata.
  std::string meta;
  AppendBytes(points.origin().data(), 3 * sizeof(double), &meta);
  meta += EncodeSchema(SummaryOfPoints(summary, points));
  AppendValue(static_cast<std::uint32_t>(points.next_id()), &meta);
  AppendValue(static_cast<std::uint64_t>(points.size()), &meta);
  AppendValue(static_cast<std::uint32_t>(points.metadata().size()), &meta);
  for (const auto& [key, value] : points.metadata()) {
    AppendString(key, &meta);
    AppendString(value, &meta);
  }
  if (auto s = put("meta", 0, meta); !s.ok()) return s;

  std::vector<Slot> live;
  live.reserve(points.size());
  for (Slot s = 0; s < points.slot_count(); ++s) {
    if (points.is_live(s)) live.push_back(s);
  }
  const std::size_t chunk_points = options_.snapshot_chunk_points;
  std::string buffer;
  for (std::size_t begin = 0, chunk = 0; begin < live.size(); begin += chunk_points, ++chunk) {
    const std::size_t end = std::min(live.size(), begin + chunk_points);
    auto column = [&](std::string_view name, auto&& values) -> absl::Status {
      buffer.clear();
      for (std::size_t i = begin; i < end; ++i) AppendValue(values[live[i]], &buffer);
      return put(name, static_cast<std::int64_t>(chunk), buffer);
    };
    if (auto s = column("ids", points.ids()); !s.ok()) return s;
    if (auto s = column("positions", points.positions()); !s.ok()) return s;
    if (points.has_normals()) {
      if (auto s = column("normals", points.normals()); !s.ok()) return s;
    }
    if (points.has_colors()) {
      if (auto s = column("colors", points.colors()); !s.ok()) return s;
    }
    if (points.has_radii()) {
      if (auto s = column("radii", points.radii()); !s.ok()) return s;
    }
    for (std::size_t a = 0; a < points.attributes().size(); ++a) {
      if (auto s = column(absl::StrCat("attr.", a), points.attribute(static_cast<int>(a)));
          !s.ok()) {
        return s;
      }
    }
  }
  {
    auto stmt = Prepare(
        "UPDATE sessions SET snapshot_version=?, journal_count=0, journal_bytes=0 WHERE id=?");
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    q.Bind(1, version).Bind(2, id);
    if (q.Step() != SQLITE_DONE) return Error("recording the snapshot");
  }
  {
    auto stmt = Prepare("DELETE FROM journal WHERE session_id=? AND version<=? AND stack=0");
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    q.Bind(1, id).Bind(2, version);
    if (q.Step() != SQLITE_DONE) return Error("compacting the journal");
  }
  return absl::OkStatus();
}

absl::Status SessionStore::SaveSelection(std::string_view session_id, std::string_view client,
                                         const Selection& selection) {
  std::lock_guard lock(mu_);
  const std::span<const PointId> ids = selection.ids();
  std::string data;
  AppendBytes(ids.data(), ids.size() * sizeof(PointId), &data);
  auto stmt = Prepare(
      "INSERT OR REPLACE INTO selections(session_id, client, ids, checksum) VALUES(?,?,?,?)");
  if (!stmt.ok()) return stmt.status();
  Statement q(*stmt);
  q.Bind(1, session_id).Bind(2, client).BindBlob(3, data);
  q.Bind(4, static_cast<std::int64_t>(Checksum(data)));
  if (q.Step() != SQLITE_DONE) return Error("saving a selection");
  return absl::OkStatus();
}

absl::StatusOr<std::size_t> SessionStore::JournalRows(std::string_view session_id) {
  std::lock_guard lock(mu_);
  auto stmt = Prepare("SELECT COUNT(*) FROM journal WHERE session_id=?");
  if (!stmt.ok()) return stmt.status();
  Statement q(*stmt);
  q.Bind(1, session_id);
  if (q.Step() != SQLITE_ROW) return Error("counting journal rows");
  return static_cast<std::size_t>(sqlite3_column_int64(q.get(), 0));
}

namespace {

absl::Status Corrupt(std::string_view session_id, std::string_view what) {
  return absl::DataLossError(absl::StrCat("session store is corrupt: session '",
                                          AbslView(session_id), "': ", AbslView(what)));
}

}  // namespace

absl::StatusOr<RecoveredSession> SessionStore::LoadSession(std::string_view id) {
  std::lock_guard lock(mu_);
  absl::StatusOr<SessionSummary> found = FindSessionLocked(id);
  if (!found.ok()) return found.status();
  RecoveredSession out;
  out.summary = *found;
  const std::string& sid = out.summary.id;

  std::int64_t snapshot_version = 0;
  {
    auto stmt = Prepare("SELECT snapshot_version FROM sessions WHERE id=?");
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    q.Bind(1, sid);
    if (q.Step() != SQLITE_ROW) return Error("reading the snapshot version");
    snapshot_version = sqlite3_column_int64(q.get(), 0);
  }

  auto chunks = Prepare(
      "SELECT chunk, data, checksum, version FROM snapshots WHERE session_id=? AND column_name=? "
      "ORDER BY chunk");
  if (!chunks.ok()) return chunks.status();
  // Reads every chunk of a column into `out`, checking checksums and the chunk sequence.
  auto read_column = [&](std::string_view name, std::string* bytes) -> absl::Status {
    Statement q(*chunks);
    q.Bind(1, sid).Bind(2, name);
    bytes->clear();
    std::int64_t expected_chunk = 0;
    int rc;
    while ((rc = q.Step()) == SQLITE_ROW) {
      const std::string_view data = ColumnBlob(q.get(), 1);
      if (sqlite3_column_int64(q.get(), 0) != expected_chunk ||
          sqlite3_column_int64(q.get(), 3) != snapshot_version) {
        return Corrupt(sid, absl::StrCat("snapshot column '", AbslView(name), "' is missing chunk ",
                                         expected_chunk));
      }
      if (static_cast<std::uint64_t>(sqlite3_column_int64(q.get(), 2)) != Checksum(data)) {
        return Corrupt(sid, absl::StrCat("snapshot column '", AbslView(name), "' chunk ",
                                         expected_chunk, " fails its checksum"));
      }
      bytes->append(data.data(), data.size());
      ++expected_chunk;
    }
    if (rc != SQLITE_DONE) return Error("reading a snapshot");
    return absl::OkStatus();
  };

  std::string bytes;
  if (auto s = read_column("meta", &bytes); !s.ok()) return s;
  ByteReader meta(bytes);
  Eigen::Vector3d origin;
  SessionSummary schema;
  std::uint32_t next_id = 0;
  std::uint64_t count = 0;
  std::uint32_t metadata_count = 0;
  if (!meta.Read(origin.data(), 3 * sizeof(double)) || !DecodeSchema(meta, &schema) ||
      !meta.ReadValue(&next_id) || !meta.ReadValue(&count) || !meta.ReadValue(&metadata_count)) {
    return Corrupt(sid, "the snapshot meta row is malformed");
  }
  PointSet& points = out.points;
  points.set_origin(origin);
  for (std::uint32_t i = 0; i < metadata_count; ++i) {
    std::string key;
    std::string value;
    if (!meta.ReadString(&key) || !meta.ReadString(&value)) {
      return Corrupt(sid, "the snapshot metadata is malformed");
    }
    points.metadata()[key] = value;
  }
  if (schema.has_normals) points.EnableNormals();
  if (schema.has_colors) points.EnableColors();
  if (schema.has_radii) points.EnableRadii();
  for (const AttributeSpec& spec : schema.attributes) {
    if (auto s = points.AddAttribute(spec); !s.ok()) return Corrupt(sid, std::string(s.message()));
  }

  // Decodes a column of fixed-size values and hands each to `set(i, value)`.
  auto load = [&](std::string_view name, auto sample, auto&& set) -> absl::Status {
    using T = decltype(sample);
    if (auto s = read_column(name, &bytes); !s.ok()) return s;
    if (bytes.size() != count * sizeof(T)) {
      return Corrupt(sid, absl::StrCat("snapshot column '", AbslView(name), "' holds ",
                                       bytes.size(), " bytes for ", count, " points"));
    }
    for (std::size_t i = 0; i < count; ++i) {
      T value;
      std::memcpy(static_cast<void*>(&value), bytes.data() + i * sizeof(T), sizeof(T));
      set(i, value);
    }
    return absl::OkStatus();
  };
  std::vector<PointId> ids;
  ids.reserve(count);
  if (auto s = load("ids", PointId{}, [&](std::size_t, PointId v) { ids.push_back(v); }); !s.ok()) {
    return s;
  }
  points.Reserve(count);
  bool ids_ok = true;
  if (auto s = load("positions", Eigen::Vector3f{},
                    [&](std::size_t i, const Eigen::Vector3f& p) {
                      ids_ok = ids_ok && points.Restore(ids[i], p) != kNoSlot;
                    });
      !s.ok()) {
    return s;
  }
  if (!ids_ok) return Corrupt(sid, "the snapshot repeats a point id");
  // Fresh slots 0..count-1 in snapshot order.
  if (schema.has_normals) {
    auto column = points.mutable_normals();
    if (auto s = load("normals", Eigen::Vector3f{},
                      [&](std::size_t i, const Eigen::Vector3f& v) { column[i] = v; });
        !s.ok()) {
      return s;
    }
  }
  if (schema.has_colors) {
    auto column = points.mutable_colors();
    if (auto s = load("colors", Rgba{}, [&](std::size_t i, Rgba v) { column[i] = v; }); !s.ok()) {
      return s;
    }
  }
  if (schema.has_radii) {
    auto column = points.mutable_radii();
    if (auto s = load("radii", 0.0f, [&](std::size_t i, float v) { column[i] = v; }); !s.ok()) {
      return s;
    }
  }
  for (std::size_t a = 0; a < schema.attributes.size(); ++a) {
    auto column = points.mutable_attribute(static_cast<int>(a));
    if (auto s =
            load(absl::StrCat("attr.", a), 0.0, [&](std::size_t i, double v) { column[i] = v; });
        !s.ok()) {
      return s;
    }
  }
  if (points.next_id() < next_id) {
    // Ids were issued beyond the live ones (points added, then removed); advance the counter
    // so that they are never handed out again: restore the last issued id, then drop it.
    points.Restore(next_id - 1, Eigen::Vector3f::Zero());
    points.Erase(next_id - 1);
    points.Compact();
  }

  // Replay the journal above the snapshot; collect the history stacks.
  {
    auto stmt = Prepare(
        "SELECT version, stack, data, checksum FROM journal WHERE session_id=? ORDER BY version");
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    q.Bind(1, sid);
    std::uint64_t version = static_cast<std::uint64_t>(snapshot_version);
    int rc;
    while ((rc = q.Step()) == SQLITE_ROW) {
      const auto row_version = static_cast<std::uint64_t>(sqlite3_column_int64(q.get(), 0));
      const auto stack = static_cast<HistoryStack>(sqlite3_column_int(q.get(), 1));
      const std::string_view data = ColumnBlob(q.get(), 2);
      const bool replay = row_version > static_cast<std::uint64_t>(snapshot_version);
      if (!replay && stack == HistoryStack::kNone) continue;
      if (static_cast<std::uint64_t>(sqlite3_column_int64(q.get(), 3)) != Checksum(data)) {
        return Corrupt(sid, absl::StrCat("journal entry ", row_version, " fails its checksum"));
      }
      absl::StatusOr<Delta> delta = DecodeDelta(data);
      if (!delta.ok() || delta->version != row_version) {
        return Corrupt(sid, absl::StrCat("journal entry ", row_version, " is malformed"));
      }
      if (replay) {
        if (row_version != version + 1) {
          return Corrupt(sid,
                         absl::StrCat("journal jumps from version ", version, " to ", row_version));
        }
        if (auto s = ApplyDelta(*delta, &points); !s.ok()) {
          return Corrupt(
              sid, absl::StrCat("journal entry ", row_version, " does not apply: ", s.message()));
        }
        version = row_version;
      }
      auto shared = std::make_shared<const Delta>(*std::move(delta));
      if (stack == HistoryStack::kUndo) out.undo.push_back(std::move(shared));
      if (stack == HistoryStack::kRedo) out.redo.push_back(std::move(shared));
    }
    if (rc != SQLITE_DONE) return Error("reading the journal");
    if (version != out.summary.version) {
      return Corrupt(sid, absl::StrCat("the catalog says version ", out.summary.version,
                                       " but the journal ends at ", version));
    }
    out.version = version;
  }

  {
    auto stmt = Prepare("SELECT client, ids, checksum FROM selections WHERE session_id=?");
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    q.Bind(1, sid);
    int rc;
    while ((rc = q.Step()) == SQLITE_ROW) {
      const std::string client(ColumnText(q.get(), 0));
      const std::string_view data = ColumnBlob(q.get(), 1);
      if (static_cast<std::uint64_t>(sqlite3_column_int64(q.get(), 2)) != Checksum(data) ||
          data.size() % sizeof(PointId) != 0) {
        return Corrupt(sid,
                       absl::StrCat("the selection of client '", client, "' fails its checksum"));
      }
      std::vector<PointId> sel(data.size() / sizeof(PointId));
      if (!sel.empty()) std::memcpy(sel.data(), data.data(), data.size());
      Selection selection(std::move(sel));
      selection.Prune(points);
      out.selections.emplace(client, std::move(selection));
    }
    if (rc != SQLITE_DONE) return Error("reading selections");
  }
  out.summary = SummaryOfPoints(out.summary, points);
  out.summary.points = points.size();
  return out;
}

}  // namespace scanclean
