#include "server/session/catalog.h"

#include <sqlite3.h>

#include <filesystem>
#include <system_error>

#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"
#include "server/session/session_manager.h"
#include "server/session/sqlite_db.h"
#include "server/session/store_format.h"

namespace scanclean {
namespace {

constexpr const char* kCatalogTables = R"sql(
CREATE TABLE IF NOT EXISTS store_meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS sessions(
  id TEXT PRIMARY KEY,
  name TEXT NOT NULL UNIQUE,
  created_unix_ms INTEGER NOT NULL);
)sql";

// Opens a catalog file that passed CheckDatabaseFile, or says why it is not usable.
absl::StatusOr<std::unique_ptr<SqliteDb>> OpenSound(const std::string& path) {
  absl::StatusOr<std::unique_ptr<SqliteDb>> db =
      SqliteDb::Open(path, SqliteDb::Mode::kReadWriteCreate);
  if (!db.ok()) return db.status();
  for (const char* pragma : {"PRAGMA journal_mode=WAL", "PRAGMA synchronous=NORMAL"}) {
    if (auto s = (*db)->Exec(pragma); !s.ok()) return s;
  }
  if (auto s = (*db)->QuickCheck(); !s.ok()) return s;
  if (auto s = (*db)->Exec(kCatalogTables); !s.ok()) return s;
  auto stmt = (*db)->Prepare("SELECT value FROM store_meta WHERE key='layout'");
  if (!stmt.ok()) return stmt.status();
  {
    Statement q(*stmt);
    const int rc = q.Step();
    if (rc == SQLITE_ROW && q.Text(0) != std::to_string(store::kCatalogLayout)) {
      return absl::FailedPreconditionError(absl::StrCat("the catalog '", path, "' has layout ",
                                                        AbslView(q.Text(0)), ", this build reads ",
                                                        store::kCatalogLayout));
    }
    if (rc != SQLITE_ROW && rc != SQLITE_DONE) return (*db)->Error("reading the layout");
  }
  if (auto s = (*db)->Exec(absl::StrCat("INSERT OR IGNORE INTO store_meta VALUES('layout','",
                                        store::kCatalogLayout, "')"));
      !s.ok()) {
    return s;
  }
  return db;
}

}  // namespace

Catalog::Catalog(std::unique_ptr<SqliteDb> db) : db_(std::move(db)) {}
Catalog::~Catalog() = default;

absl::StatusOr<std::unique_ptr<Catalog>> Catalog::Open(const std::string& path,
                                                       std::string* replaced) {
  replaced->clear();
  const DatabaseFileCheck file = CheckDatabaseFile(path);
  absl::Status damage = file.exists ? file.status : absl::OkStatus();
  if (damage.ok()) {
    absl::StatusOr<std::unique_ptr<SqliteDb>> db = OpenSound(path);
    if (db.ok()) return std::unique_ptr<Catalog>(new Catalog(*std::move(db)));
    if (!absl::IsDataLoss(db.status())) return db.status();
    damage = db.status();
  }
  // Keep the damaged file for inspection; start a new catalog.
  const std::string aside = absl::StrCat(path, ".damaged-", store::NowUnixMs());
  std::error_code ec;
  std::filesystem::rename(path, aside, ec);
  if (ec) {
    return absl::UnavailableError(
        absl::StrCat("cannot move the damaged catalog '", path, "' aside: ", ec.message()));
  }
  for (const char* suffix : {"-wal", "-shm"}) {
    std::filesystem::rename(path + suffix, aside + suffix, ec);
  }
  *replaced = absl::StrCat(damage.message(), "; kept as '", aside, "'");
  absl::StatusOr<std::unique_ptr<SqliteDb>> db = OpenSound(path);
  if (!db.ok()) return db.status();
  return std::unique_ptr<Catalog>(new Catalog(*std::move(db)));
}

absl::StatusOr<CatalogContents> Catalog::Read() {
  std::lock_guard lock(mu_);
  auto stmt = db_->Prepare(
      "SELECT rowid, id, name, created_unix_ms, typeof(created_unix_ms) FROM sessions "
      "ORDER BY created_unix_ms, rowid");
  if (!stmt.ok()) return stmt.status();
  Statement q(*stmt);
  CatalogContents out;
  int rc;
  while ((rc = q.Step()) == SQLITE_ROW) {
    CatalogEntry entry;
    entry.id = std::string(q.Text(1));
    entry.name = std::string(q.Text(2));
    entry.created_unix_ms = q.Int(3);
    std::string why;
    if (!LooksLikeSessionId(entry.id)) {
      why = "its id is not a session id";
    } else if (entry.name.empty() || entry.name.size() > 256) {
      why = "its name is empty or too long";
    } else if (q.Text(4) != "integer") {
      why = "its creation time is not a number";
    }
    if (!why.empty()) {
      out.malformed.push_back(
          absl::StrCat("catalog row ", q.Int(0), " (id '", entry.id.substr(0, 64), "'): ", why));
      continue;
    }
    out.entries.push_back(std::move(entry));
  }
  if (rc != SQLITE_DONE) return db_->Error("reading the catalog");
  return out;
}

absl::Status Catalog::Add(const CatalogEntry& entry) {
  std::lock_guard lock(mu_);
  auto stmt = db_->Prepare("INSERT INTO sessions(id, name, created_unix_ms) VALUES(?,?,?)");
  if (!stmt.ok()) return stmt.status();
  Statement q(*stmt);
  q.Bind(1, entry.id).Bind(2, entry.name).Bind(3, entry.created_unix_ms);
  const int rc = q.Step();
  if ((rc & 0xff) == SQLITE_CONSTRAINT) {
    return absl::AlreadyExistsError(absl::StrCat("a session named '", entry.name, "' exists"));
  }
  if (rc != SQLITE_DONE) return db_->Error("adding a session to the catalog");
  return absl::OkStatus();
}

absl::Status Catalog::Put(const CatalogEntry& entry) {
  std::lock_guard lock(mu_);
  Transaction txn(db_.get());
  if (!txn.began()) return db_->Error("beginning a transaction");
  for (const char* sql : {"DELETE FROM sessions WHERE id=?", "DELETE FROM sessions WHERE name=?"}) {
    auto stmt = db_->Prepare(sql);
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    q.Bind(1, std::string_view(sql).find("name") == std::string_view::npos ? entry.id : entry.name);
    if (q.Step() != SQLITE_DONE) return db_->Error("repairing the catalog");
  }
  auto stmt = db_->Prepare("INSERT INTO sessions(id, name, created_unix_ms) VALUES(?,?,?)");
  if (!stmt.ok()) return stmt.status();
  {
    Statement q(*stmt);
    q.Bind(1, entry.id).Bind(2, entry.name).Bind(3, entry.created_unix_ms);
    if (q.Step() != SQLITE_DONE) return db_->Error("repairing the catalog");
  }
  if (!txn.Commit()) return db_->Error("committing a catalog repair");
  return absl::OkStatus();
}

absl::Status Catalog::Remove(std::string_view id) {
  std::lock_guard lock(mu_);
  auto stmt = db_->Prepare("DELETE FROM sessions WHERE id=?");
  if (!stmt.ok()) return stmt.status();
  Statement q(*stmt);
  q.Bind(1, id);
  if (q.Step() != SQLITE_DONE) return db_->Error("removing a session from the catalog");
  return absl::OkStatus();
}

}  // namespace scanclean
