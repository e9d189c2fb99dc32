// Catalog: the small database that names the sessions of a data directory.
#ifndef SCANCLEAN_SERVER_SESSION_CATALOG_H_
#define SCANCLEAN_SERVER_SESSION_CATALOG_H_

#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace scanclean {

class SqliteDb;

// One session of the catalog.
struct CatalogEntry {
  std::string id;
  std::string name;
  std::int64_t created_unix_ms = 0;
};

// What reading the catalog found: its entries, and the rows it could not use.
struct CatalogContents {
  std::vector<CatalogEntry> entries;   // in creation order
  std::vector<std::string> malformed;  // one line per unusable row, saying why
};

// `catalog.db`: id, unique name and creation time of every session. Each session's own file
// repeats them (its meta row), so the catalog can be rebuilt from the session files; it is
// the index that keeps names unique and listings fast. Thread-safe.
class Catalog {
 public:
  // Opens (creating if missing) the catalog at `path`. A file that is not a sound database
  // (0 bytes, other bytes, truncated, failing SQLite's check) is moved aside to
  // `<path>.damaged-<unix ms>` and a new, empty catalog is made; `*replaced` then names the
  // damage (the caller rebuilds the entries from the session files).
  static absl::StatusOr<std::unique_ptr<Catalog>> Open(const std::string& path,
                                                       std::string* replaced);
  ~Catalog();
  Catalog(const Catalog&) = delete;
  Catalog& operator=(const Catalog&) = delete;

  absl::StatusOr<CatalogContents> Read();
  // AlreadyExists when the id or the name is taken.
  absl::Status Add(const CatalogEntry& entry);
  // Inserts or replaces the entry of `entry.id` (repairs from a session file).
  absl::Status Put(const CatalogEntry& entry);
  // Removes the entry (no error when it is not there).
  absl::Status Remove(std::string_view id);

 private:
  explicit Catalog(std::unique_ptr<SqliteDb> db);
  std::mutex mu_;
  std::unique_ptr<SqliteDb> db_;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_SESSION_CATALOG_H_
