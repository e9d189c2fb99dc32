// The SQLite adapter of the session layer: one connection, prepared statements, transactions,
// and the checks that tell a database file from a damaged or missing one.
#ifndef SCANCLEAN_SERVER_SESSION_SQLITE_DB_H_
#define SCANCLEAN_SERVER_SESSION_SQLITE_DB_H_

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <string_view>
#include <utility>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

struct sqlite3;
struct sqlite3_stmt;

namespace scanclean {

// What a file on disk holds, judged from its size and header before SQLite opens it (SQLite
// takes a 0-byte file for an empty database and would silently start afresh).
struct DatabaseFileCheck {
  bool exists = false;
  std::uint64_t bytes = 0;
  // OK for a database whose header is sound and whose file holds every page the header
  // counts; DataLoss naming what is wrong otherwise ("0 bytes", "not a SQLite database",
  // "truncated: 12288 of 40960 bytes"). NotFound when the file does not exist.
  absl::Status status;
};
DatabaseFileCheck CheckDatabaseFile(const std::string& path);

// Copies the database at `source` to `dest` (which must not exist) with SQLite's online
// backup API, from a connection of its own: one consistent version, while other connections
// go on writing (WAL).
absl::Status BackupDatabase(const std::string& source, const std::string& dest);

// One connection (not shared between threads without the owner's lock).
class SqliteDb {
 public:
  enum class Mode { kReadWrite, kReadWriteCreate, kReadOnly };

  // Opens `path`. Errors are Unavailable (cannot open) or DataLoss (not a database).
  static absl::StatusOr<std::unique_ptr<SqliteDb>> Open(const std::string& path, Mode mode);
  ~SqliteDb();
  SqliteDb(const SqliteDb&) = delete;
  SqliteDb& operator=(const SqliteDb&) = delete;

  sqlite3* get() const { return db_; }
  const std::string& path() const { return path_; }

  // Runs one or more statements. Internal (DataLoss for SQLITE_CORRUPT / SQLITE_NOTADB).
  absl::Status Exec(std::string_view sql);
  // A cached prepared statement.
  absl::StatusOr<sqlite3_stmt*> Prepare(std::string_view sql);
  // The status of the last failed call, naming `what`: DataLoss when SQLite reports damage,
  // Internal otherwise.
  absl::Status Error(std::string_view what) const;
  // PRAGMA quick_check: OK, or DataLoss with SQLite's first complaint.
  absl::Status QuickCheck();

 private:
  SqliteDb(std::string path, sqlite3* db) : path_(std::move(path)), db_(db) {}
  std::string path_;
  sqlite3* db_ = nullptr;
  std::map<std::string, sqlite3_stmt*, std::less<>> statements_;
};

// A prepared statement in use: binds parameters, resets on scope exit.
class Statement {
 public:
  explicit Statement(sqlite3_stmt* stmt) : stmt_(stmt) {}
  ~Statement();
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  Statement& Bind(int i, std::string_view text);
  // The caller keeps `blob` alive until the statement has been stepped.
  Statement& BindBlob(int i, std::string_view blob);
  Statement& Bind(int i, std::int64_t value);
  // SQLITE_ROW, SQLITE_DONE or an error code.
  int Step();
  sqlite3_stmt* get() const { return stmt_; }

  std::int64_t Int(int col) const;
  std::string_view Text(int col) const;
  std::string_view Blob(int col) const;
  // SQLITE_INTEGER, SQLITE_TEXT, ... of a result column.
  int Type(int col) const;

 private:
  sqlite3_stmt* stmt_;
};

// BEGIN IMMEDIATE ... COMMIT; rolls back unless committed.
class Transaction {
 public:
  explicit Transaction(SqliteDb* db);
  ~Transaction();
  Transaction(const Transaction&) = delete;
  Transaction& operator=(const Transaction&) = delete;
  bool began() const { return began_; }
  bool Commit();

 private:
  SqliteDb* db_;
  bool began_ = false;
  bool done_ = false;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_SESSION_SQLITE_DB_H_
