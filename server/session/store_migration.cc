#include "server/session/store_migration.h"

#include <spdlog/spdlog.h>
#include <sqlite3.h>

#include <filesystem>
#include <system_error>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/session/catalog.h"
#include "server/session/session_manager.h"
#include "server/session/sqlite_db.h"
#include "server/session/store_format.h"

namespace scanclean::store {
namespace {

namespace fs = std::filesystem;

struct OldSession {
  std::string id;
  std::string name;
  std::int64_t created_unix_ms = 0;
};

absl::StatusOr<std::vector<OldSession>> ReadOldCatalog(SqliteDb& old) {
  auto stmt = old.Prepare("SELECT id, name, created_unix_ms FROM sessions ORDER BY rowid");
  if (!stmt.ok()) return stmt.status();
  Statement q(*stmt);
  std::vector<OldSession> out;
  int rc;
  while ((rc = q.Step()) == SQLITE_ROW) {
    OldSession s{std::string(q.Text(0)), std::string(q.Text(1)), q.Int(2)};
    if (!LooksLikeSessionId(s.id) || s.name.empty()) {
      spdlog::error("migration: skipping a malformed catalog row (id '{}')", s.id.substr(0, 64));
      continue;
    }
    out.push_back(std::move(s));
  }
  if (rc != SQLITE_DONE) return old.Error("reading the old catalog");
  return out;
}

// Writes sessions/<id>.db under `dir` from the rows of `old_path`.
absl::Status MigrateSession(const std::string& old_path, const std::string& dir,
                            const OldSession& session) {
  const std::string path = (fs::path(dir) / "sessions" / absl::StrCat(session.id, ".db")).string();
  absl::StatusOr<std::unique_ptr<SqliteDb>> db =
      SqliteDb::Open(path, SqliteDb::Mode::kReadWriteCreate);
  if (!db.ok()) return db.status();
  SqliteDb& to = **db;
  if (auto s = to.Exec(kSessionTables); !s.ok()) return s;
  auto stmt = to.Prepare("ATTACH DATABASE ? AS old");
  if (!stmt.ok()) return stmt.status();
  {
    Statement q(*stmt);
    q.Bind(1, old_path);
    if (q.Step() != SQLITE_DONE) return to.Error("attaching the old store");
  }
  Transaction txn(&to);
  if (!txn.began()) return to.Error("beginning a transaction");
  const std::string id = session.id;
  const std::string sql = absl::StrCat(
      "INSERT INTO meta SELECT 0, ", kSessionLayout,
      ", id, name, created_unix_ms, version, points, bounds, schema, undo_depth, redo_depth, "
      "snapshot_version, 1, journal_count, journal_bytes, 1 FROM old.sessions WHERE id='",
      id, "';",
      "INSERT INTO snapshots SELECT 1, version, column_name, chunk, data, checksum FROM "
      "old.snapshots WHERE session_id='",
      id, "';",
      "INSERT INTO journal SELECT version, tool, client, stack, data, checksum FROM old.journal "
      "WHERE session_id='",
      id, "';",
      "INSERT INTO selections SELECT client, ids, checksum FROM old.selections WHERE "
      "session_id='",
      id, "';");
  if (auto s = to.Exec(sql); !s.ok()) return s;
  if (!txn.Commit()) return to.Error("committing the migrated session");
  return to.Exec("DETACH DATABASE old");
}

}  // namespace

absl::Status MigrateSingleFileStore(const std::string& data_dir, const SessionStore::Options&) {
  const fs::path root(data_dir);
  const std::string old_path = (root / "scanclean.db").string();
  const std::string kept = old_path + ".migrated";
  std::error_code ec;
  if (!fs::exists(old_path, ec)) return absl::OkStatus();
  if (fs::exists(root / "catalog.db", ec)) {
    // Migrated; only the old file's final move was cut short.
    for (const char* suffix : {"", "-wal", "-shm"}) {
      fs::rename(old_path + suffix, kept + suffix, ec);
    }
    return absl::OkStatus();
  }
  spdlog::info("session store at {}: migrating scanclean.db to one file per session", data_dir);
  const DatabaseFileCheck check = CheckDatabaseFile(old_path);
  if (!check.status.ok()) {
    return absl::DataLossError(absl::StrCat("cannot migrate the store: ", check.status.message()));
  }
  const fs::path work = root / "migrating";
  fs::remove_all(work, ec);
  fs::create_directories(work / "sessions", ec);
  if (ec) return absl::UnavailableError(absl::StrCat("cannot migrate: ", ec.message()));
  std::vector<OldSession> sessions;
  {
    absl::StatusOr<std::unique_ptr<SqliteDb>> old =
        SqliteDb::Open(old_path, SqliteDb::Mode::kReadWrite);
    if (!old.ok()) return old.status();
    absl::StatusOr<std::vector<OldSession>> read = ReadOldCatalog(**old);
    if (!read.ok()) return read.status();
    sessions = *std::move(read);
  }
  {
    std::string replaced;
    absl::StatusOr<std::unique_ptr<Catalog>> catalog =
        Catalog::Open((work / "catalog.db").string(), &replaced);
    if (!catalog.ok()) return catalog.status();
    for (const OldSession& session : sessions) {
      if (auto s = MigrateSession(old_path, work.string(), session); !s.ok()) return s;
      if (auto s = (*catalog)->Add({session.id, session.name, session.created_unix_ms}); !s.ok()) {
        return s;
      }
    }
  }
  // Into place: the session files, then the catalog (from here on the migration is done).
  for (const auto& file : fs::directory_iterator(work / "sessions", ec)) {
    fs::rename(file.path(), root / "sessions" / file.path().filename(), ec);
    if (ec) return absl::UnavailableError(absl::StrCat("cannot migrate: ", ec.message()));
  }
  fs::rename(work / "catalog.db", root / "catalog.db", ec);
  if (ec) return absl::UnavailableError(absl::StrCat("cannot migrate: ", ec.message()));
  for (const char* suffix : {"", "-wal", "-shm"}) fs::rename(old_path + suffix, kept + suffix, ec);
  fs::remove_all(work, ec);
  spdlog::info("session store at {}: migrated {} sessions; the old file is kept as {}", data_dir,
               sessions.size(), kept);
  return absl::OkStatus();
}

}  // namespace scanclean::store
