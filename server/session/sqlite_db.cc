#include "server/session/sqlite_db.h"

#include <sqlite3.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <system_error>

#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"

namespace scanclean {
namespace {

constexpr char kMagic[16] = {'S', 'Q', 'L', 'i', 't', 'e', ' ', 'f',
                             'o', 'r', 'm', 'a', 't', ' ', '3', '\0'};

std::uint32_t BigEndian(const unsigned char* p, int bytes) {
  std::uint32_t v = 0;
  for (int i = 0; i < bytes; ++i) v = v << 8 | p[i];
  return v;
}

bool IsDamageCode(int rc) {
  const int primary = rc & 0xff;
  return primary == SQLITE_CORRUPT || primary == SQLITE_NOTADB;
}

}  // namespace

DatabaseFileCheck CheckDatabaseFile(const std::string& path) {
  DatabaseFileCheck check;
  std::error_code ec;
  const auto size = std::filesystem::file_size(path, ec);
  if (ec) {
    check.status = absl::NotFoundError(absl::StrCat("'", path, "' does not exist"));
    return check;
  }
  check.exists = true;
  check.bytes = size;
  if (size == 0) {
    check.status = absl::DataLossError(absl::StrCat("'", path, "' is empty (0 bytes)"));
    return check;
  }
  unsigned char header[100] = {};
  std::ifstream in(path, std::ios::binary);
  in.read(reinterpret_cast<char*>(header), sizeof(header));
  if (in.gcount() < static_cast<std::streamsize>(sizeof(header)) ||
      std::memcmp(header, kMagic, sizeof(kMagic)) != 0) {
    check.status = absl::DataLossError(
        absl::StrCat("'", path, "' is not a SQLite database (", size, " bytes)"));
    return check;
  }
  const std::uint32_t raw_page = BigEndian(header + 16, 2);
  const std::uint64_t page_size = raw_page == 1 ? 65536 : raw_page;
  if (page_size < 512 || (page_size & (page_size - 1)) != 0) {
    check.status = absl::DataLossError(
        absl::StrCat("'", path, "' has a damaged header (page size ", raw_page, ")"));
    return check;
  }
  // The in-header page count is valid when the change counter matches version-valid-for.
  const std::uint32_t pages = BigEndian(header + 28, 4);
  if (BigEndian(header + 24, 4) == BigEndian(header + 92, 4) && pages > 0 &&
      size < pages * page_size) {
    check.status = absl::DataLossError(absl::StrCat("'", path, "' is truncated: it holds ", size,
                                                    " of its ", pages * page_size, " bytes"));
    return check;
  }
  check.status = absl::OkStatus();
  return check;
}

absl::Status BackupDatabase(const std::string& source, const std::string& dest) {
  std::error_code ec;
  if (std::filesystem::exists(dest, ec)) {
    return absl::AlreadyExistsError(absl::StrCat("'", dest, "' exists"));
  }
  absl::StatusOr<std::unique_ptr<SqliteDb>> from =
      SqliteDb::Open(source, SqliteDb::Mode::kReadWrite);
  if (!from.ok()) return from.status();
  absl::StatusOr<std::unique_ptr<SqliteDb>> to =
      SqliteDb::Open(dest, SqliteDb::Mode::kReadWriteCreate);
  if (!to.ok()) return to.status();
  sqlite3_backup* backup = sqlite3_backup_init((*to)->get(), "main", (*from)->get(), "main");
  if (backup == nullptr) return (*to)->Error("starting a backup");
  // One step: the whole copy under one read transaction of the source.
  const int rc = sqlite3_backup_step(backup, -1);
  sqlite3_backup_finish(backup);
  if (rc != SQLITE_DONE) return (*to)->Error(absl::StrCat("copying '", source, "'"));
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<SqliteDb>> SqliteDb::Open(const std::string& path, Mode mode) {
  int flags = SQLITE_OPEN_NOMUTEX;
  switch (mode) {
    case Mode::kReadWrite:
      flags |= SQLITE_OPEN_READWRITE;
      break;
    case Mode::kReadWriteCreate:
      flags |= SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE;
      break;
    case Mode::kReadOnly:
      flags |= SQLITE_OPEN_READONLY;
      break;
  }
  sqlite3* db = nullptr;
  const int rc = sqlite3_open_v2(path.c_str(), &db, flags, nullptr);
  if (rc != SQLITE_OK) {
    std::string message = db != nullptr ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
    if (db != nullptr) sqlite3_close(db);
    const std::string text = absl::StrCat("cannot open '", path, "': ", message);
    return IsDamageCode(rc) ? absl::DataLossError(text) : absl::UnavailableError(text);
  }
  sqlite3_extended_result_codes(db, 1);
  sqlite3_busy_timeout(db, 10000);
  return std::unique_ptr<SqliteDb>(new SqliteDb(path, db));
}

SqliteDb::~SqliteDb() {
  for (auto& [sql, stmt] : statements_) sqlite3_finalize(stmt);
  if (db_ != nullptr) sqlite3_close(db_);
}

absl::Status SqliteDb::Error(std::string_view what) const {
  const std::string text =
      absl::StrCat("'", path_, "': ", AbslView(what), ": ", sqlite3_errmsg(db_));
  return IsDamageCode(sqlite3_extended_errcode(db_)) ? absl::DataLossError(text)
                                                     : absl::InternalError(text);
}

absl::Status SqliteDb::Exec(std::string_view sql) {
  char* message = nullptr;
  const std::string text(sql);
  const int rc = sqlite3_exec(db_, text.c_str(), nullptr, nullptr, &message);
  if (rc != SQLITE_OK) {
    std::string why = message != nullptr ? message : sqlite3_errstr(rc);
    sqlite3_free(message);
    const std::string full = absl::StrCat("'", path_, "': ", why);
    return IsDamageCode(rc) ? absl::DataLossError(full) : absl::InternalError(full);
  }
  return absl::OkStatus();
}

absl::StatusOr<sqlite3_stmt*> SqliteDb::Prepare(std::string_view sql) {
  auto it = statements_.find(sql);
  if (it != statements_.end()) return it->second;
  sqlite3_stmt* stmt = nullptr;
  if (sqlite3_prepare_v3(db_, sql.data(), static_cast<int>(sql.size()), SQLITE_PREPARE_PERSISTENT,
                         &stmt, nullptr) != SQLITE_OK) {
    return Error(absl::StrCat("preparing \"", AbslView(sql), "\""));
  }
  statements_.emplace(std::string(sql), stmt);
  return stmt;
}

absl::Status SqliteDb::QuickCheck() {
  absl::StatusOr<sqlite3_stmt*> stmt = Prepare("PRAGMA quick_check(1)");
  if (!stmt.ok()) return stmt.status();
  Statement q(*stmt);
  const int rc = q.Step();
  if (rc != SQLITE_ROW) return Error("checking the database");
  const std::string_view result = q.Text(0);
  if (result != "ok") {
    return absl::DataLossError(absl::StrCat("'", path_, "' fails its check: ", AbslView(result)));
  }
  return absl::OkStatus();
}

Statement::~Statement() {
  sqlite3_reset(stmt_);
  sqlite3_clear_bindings(stmt_);
}

Statement& Statement::Bind(int i, std::string_view text) {
  sqlite3_bind_text(stmt_, i, text.data(), static_cast<int>(text.size()), SQLITE_TRANSIENT);
  return *this;
}

Statement& Statement::BindBlob(int i, std::string_view blob) {
  sqlite3_bind_blob64(stmt_, i, blob.data(), blob.size(), SQLITE_STATIC);
  return *this;
}

Statement& Statement::Bind(int i, std::int64_t value) {
  sqlite3_bind_int64(stmt_, i, value);
  return *this;
}

int Statement::Step() { return sqlite3_step(stmt_); }

std::int64_t Statement::Int(int col) const { return sqlite3_column_int64(stmt_, col); }

std::string_view Statement::Text(int col) const {
  const auto* text = reinterpret_cast<const char*>(sqlite3_column_text(stmt_, col));
  return text == nullptr ? std::string_view()
                         : std::string_view(text, sqlite3_column_bytes(stmt_, col));
}

std::string_view Statement::Blob(int col) const {
  const auto* blob = static_cast<const char*>(sqlite3_column_blob(stmt_, col));
  return blob == nullptr ? std::string_view()
                         : std::string_view(blob, sqlite3_column_bytes(stmt_, col));
}

int Statement::Type(int col) const { return sqlite3_column_type(stmt_, col); }

Transaction::Transaction(SqliteDb* db) : db_(db) {
  began_ = sqlite3_exec(db_->get(), "BEGIN IMMEDIATE", nullptr, nullptr, nullptr) == SQLITE_OK;
}

Transaction::~Transaction() {
  if (began_ && !done_) sqlite3_exec(db_->get(), "ROLLBACK", nullptr, nullptr, nullptr);
}

bool Transaction::Commit() {
  done_ = sqlite3_exec(db_->get(), "COMMIT", nullptr, nullptr, nullptr) == SQLITE_OK;
  return done_;
}

}  // namespace scanclean
