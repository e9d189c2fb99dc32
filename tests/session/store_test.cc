// The store fails per session: one file per session, checked at start; a damaged file (or a
// lost write-ahead log) makes that session answer DATA_LOSS while every other one serves; a
// damaged catalog is rebuilt from the session files; the single-file store of earlier
// versions is migrated; backups are consistent copies.
#include <gtest/gtest.h>
#include <sqlite3.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <random>
#include <thread>

#include "server/session/delta_codec.h"
#include "server/session/session_manager.h"
#include "server/session/store_format.h"
#include "tests/session/session_test_util.h"

namespace scanclean {
namespace {

namespace fs = std::filesystem;
using testing::FullLattice;
using testing::RemoveEdit;
using testing::TestDir;

std::unique_ptr<SessionManager> OpenManager(const std::string& dir) {
  SessionManager::Options options;
  options.data_dir = dir;
  absl::StatusOr<std::unique_ptr<SessionManager>> manager = SessionManager::Open(options);
  EXPECT_TRUE(manager.ok()) << manager.status();
  return manager.ok() ? *std::move(manager) : nullptr;
}

// Two sessions, "a" (3 edits) and "b" (2 edits); returns their ids.
std::pair<std::string, std::string> MakeTwoSessions(const std::string& dir) {
  auto manager = OpenManager(dir);
  auto a = manager->Create("a", FullLattice(5));
  auto b = manager->Create("b", FullLattice(4));
  EXPECT_TRUE(a.ok() && b.ok());
  for (PointId p : {1u, 2u, 3u}) EXPECT_TRUE((*a)->Apply(RemoveEdit({p})).ok());
  for (PointId p : {4u, 5u}) EXPECT_TRUE((*b)->Apply(RemoveEdit({p})).ok());
  return {(*a)->id(), (*b)->id()};
}

std::string SessionFile(const std::string& dir, const std::string& id) {
  return (fs::path(dir) / "sessions" / (id + ".db")).string();
}

void WriteFile(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out << bytes;
}

std::string RandomBytes(std::size_t n) {
  std::mt19937 rng(5);
  std::string out(n, '\0');
  for (char& c : out) c = static_cast<char>(rng());
  return out;
}

void Sql(const std::string& path, const std::string& sql) {
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  char* error = nullptr;
  ASSERT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &error), SQLITE_OK) << error;
  sqlite3_close(db);
}

// `b` serves at its last version, `a` answers DATA_LOSS whose message holds `why`; both are
// listed and the health names `a`.
void ExpectOnlyADamaged(SessionManager& manager, const std::string& a, const std::string& b,
                        const std::string& why) {
  const std::vector<SessionSummary> list = manager.List();
  ASSERT_EQ(list.size(), 2u);
  absl::StatusOr<std::shared_ptr<Session>> damaged = manager.Get(a);
  EXPECT_EQ(damaged.status().code(), absl::StatusCode::kDataLoss) << damaged.status();
  EXPECT_NE(damaged.status().message().find(why), std::string::npos) << damaged.status();
  EXPECT_NE(damaged.status().message().find(a), std::string::npos) << damaged.status();
  absl::StatusOr<std::shared_ptr<Session>> good = manager.Get(b);
  ASSERT_TRUE(good.ok()) << good.status();
  EXPECT_EQ((*good)->version(), 2u);
  const StoreHealth health = manager.Health();
  ASSERT_EQ(health.damaged.size(), 1u);
  EXPECT_EQ(health.damaged[0].id, a);
  EXPECT_EQ(health.damaged[0].name, "a");
  for (const SessionSummary& s : list) EXPECT_EQ(s.damage.empty(), s.id == b) << s.id;
}

TEST(StoreTest, EachSessionHasAFileOfItsOwn) {
  const std::string dir = TestDir();
  auto [a, b] = MakeTwoSessions(dir);
  EXPECT_TRUE(fs::exists(SessionFile(dir, a)));
  EXPECT_TRUE(fs::exists(SessionFile(dir, b)));
  EXPECT_TRUE(fs::exists(fs::path(dir) / "catalog.db"));
  EXPECT_FALSE(fs::exists(fs::path(dir) / "scanclean.db"));
  auto manager = OpenManager(dir);
  EXPECT_TRUE(manager->Health().intact());
  auto s = manager->Get("a");
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ((*s)->version(), 3u);
}

TEST(StoreTest, RandomBytesInOneSessionFile) {
  const std::string dir = TestDir();
  auto [a, b] = MakeTwoSessions(dir);
  WriteFile(SessionFile(dir, a), RandomBytes(fs::file_size(SessionFile(dir, a))));
  auto manager = OpenManager(dir);
  ExpectOnlyADamaged(*manager, a, b, "not a SQLite database");
}

TEST(StoreTest, TruncatedSessionFile) {
  const std::string dir = TestDir();
  auto [a, b] = MakeTwoSessions(dir);
  fs::resize_file(SessionFile(dir, a), fs::file_size(SessionFile(dir, a)) / 2);
  auto manager = OpenManager(dir);
  ExpectOnlyADamaged(*manager, a, b, "truncated");
}

TEST(StoreTest, EmptySessionFile) {
  const std::string dir = TestDir();
  auto [a, b] = MakeTwoSessions(dir);
  fs::resize_file(SessionFile(dir, a), 0);
  auto manager = OpenManager(dir);
  ExpectOnlyADamaged(*manager, a, b, "0 bytes");
}

TEST(StoreTest, MissingSessionFile) {
  const std::string dir = TestDir();
  auto [a, b] = MakeTwoSessions(dir);
  fs::remove(SessionFile(dir, a));
  auto manager = OpenManager(dir);
  ExpectOnlyADamaged(*manager, a, b, "missing");
}

TEST(StoreTest, MissingJournalRow) {
  const std::string dir = TestDir();
  auto [a, b] = MakeTwoSessions(dir);
  Sql(SessionFile(dir, a), "DELETE FROM journal WHERE version = 2");
  auto manager = OpenManager(dir);
  ExpectOnlyADamaged(*manager, a, b, "past version 1");
}

TEST(StoreTest, DamagedSessionCanBeDeleted) {
  const std::string dir = TestDir();
  auto [a, b] = MakeTwoSessions(dir);
  fs::resize_file(SessionFile(dir, a), 0);
  {
    auto manager = OpenManager(dir);
    ASSERT_TRUE(manager->Delete("a").ok());
    EXPECT_TRUE(manager->Health().intact());
  }
  EXPECT_FALSE(fs::exists(SessionFile(dir, a)));
  auto manager = OpenManager(dir);
  EXPECT_EQ(manager->List().size(), 1u);
  EXPECT_TRUE(manager->Health().intact());
}

// A copy of the data directory taken while the manager has it open: what a crash (SIGKILL)
// leaves behind, write-ahead logs included.
void CopyCrashImage(const std::string& from, const std::string& to) {
  fs::copy(from, to, fs::copy_options::recursive);
}

TEST(StoreTest, CrashImageRecoversEveryCommittedEdit) {
  const std::string dir = TestDir();
  const std::string crash = dir + "-crash";
  std::string id;
  PointSet expected;
  {
    auto manager = OpenManager(dir);
    auto s = manager->Create("a", FullLattice(5));
    ASSERT_TRUE(s.ok());
    id = (*s)->id();
    for (PointId p = 0; p < 6; ++p) ASSERT_TRUE((*s)->Apply(RemoveEdit({p})).ok());
    ASSERT_TRUE((*s)->Undo().ok());
    expected = (*s)->Snapshot().first;
    manager->DrainMaintenance();
    ASSERT_TRUE(fs::exists(SessionFile(dir, id) + "-wal"));
    CopyCrashImage(dir, crash);
  }
  auto manager = OpenManager(crash);
  EXPECT_TRUE(manager->Health().intact());
  auto s = manager->Get(id);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ((*s)->version(), 7u);
  EXPECT_EQ((*s)->Summary().undo_depth, 5u);
  EXPECT_EQ((*s)->Summary().redo_depth, 1u);
  EXPECT_TRUE(SamePoints((*s)->Snapshot().first, expected));
  fs::remove_all(crash);
}

TEST(StoreTest, LostWriteAheadLogAfterACrashIsDamage) {
  const std::string dir = TestDir();
  const std::string crash = dir + "-crash";
  std::string a;
  std::string b;
  {
    auto manager = OpenManager(dir);
    auto sa = manager->Create("a", FullLattice(5));
    auto sb = manager->Create("b", FullLattice(4));
    ASSERT_TRUE(sa.ok() && sb.ok());
    a = (*sa)->id();
    b = (*sb)->id();
    for (PointId p = 0; p < 13; ++p) ASSERT_TRUE((*sa)->Apply(RemoveEdit({p})).ok());
    for (PointId p = 0; p < 2; ++p) ASSERT_TRUE((*sb)->Apply(RemoveEdit({p})).ok());
    manager->DrainMaintenance();
    CopyCrashImage(dir, crash);
  }
  fs::remove(SessionFile(crash, a) + "-wal");
  fs::remove(SessionFile(crash, a) + "-shm");
  auto manager = OpenManager(crash);
  ExpectOnlyADamaged(*manager, a, b, "write-ahead log");
  const StoreHealth health = manager->Health();
  ASSERT_EQ(health.damaged.size(), 1u);
  const std::string reason = health.damaged[0].reason;
  EXPECT_NE(reason.find("holds version 0"), std::string::npos) << reason;
  fs::remove_all(crash);
}

// The catalog is an index: each session file names itself, so a damaged catalog is rebuilt
// (and kept aside), never an empty store.
void ExpectCatalogRebuilt(const std::string& dir, const std::string& a, const std::string& b) {
  auto manager = OpenManager(dir);
  const std::vector<SessionSummary> list = manager->List();
  ASSERT_EQ(list.size(), 2u);
  EXPECT_EQ(list[0].id, a);
  EXPECT_EQ(list[0].name, "a");
  EXPECT_EQ(list[0].version, 3u);
  EXPECT_EQ(list[1].name, "b");
  const StoreHealth health = manager->Health();
  EXPECT_TRUE(health.damaged.empty());
  ASSERT_EQ(health.notices.size(), 1u);
  EXPECT_NE(health.notices[0].find("rebuilt"), std::string::npos) << health.notices[0];
  bool kept = false;
  for (const auto& file : fs::directory_iterator(dir)) {
    kept = kept || file.path().filename().string().starts_with("catalog.db.damaged-");
  }
  EXPECT_TRUE(kept);
  auto s = manager->Get("b");
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ((*s)->version(), 2u);
  // Names stay unique after the rebuild.
  EXPECT_EQ(manager->Create("a", FullLattice(2)).status().code(), absl::StatusCode::kAlreadyExists);
}

TEST(StoreTest, EmptyCatalogIsRebuiltFromTheSessionFiles) {
  const std::string dir = TestDir();
  auto [a, b] = MakeTwoSessions(dir);
  fs::resize_file(fs::path(dir) / "catalog.db", 0);
  ExpectCatalogRebuilt(dir, a, b);
}

TEST(StoreTest, RandomBytesCatalogIsRebuiltFromTheSessionFiles) {
  const std::string dir = TestDir();
  auto [a, b] = MakeTwoSessions(dir);
  WriteFile((fs::path(dir) / "catalog.db").string(), RandomBytes(8192));
  ExpectCatalogRebuilt(dir, a, b);
}

TEST(StoreTest, MalformedCatalogRowsAreReportedAndRepaired) {
  const std::string dir = TestDir();
  auto [a, b] = MakeTwoSessions(dir);
  const std::string catalog = (fs::path(dir) / "catalog.db").string();
  Sql(catalog, "UPDATE sessions SET id = 'garbage' WHERE name = 'a'");
  Sql(catalog, "UPDATE sessions SET created_unix_ms = 'yesterday' WHERE name = 'b'");
  Sql(catalog, "INSERT INTO sessions VALUES('s-00000000beef', 'ghost', 1)");
  auto manager = OpenManager(dir);
  const std::vector<SessionSummary> list = manager->List();
  ASSERT_EQ(list.size(), 3u);
  const StoreHealth health = manager->Health();
  // The two malformed rows are named; both sessions were restored from their files.
  std::string notices;
  for (const std::string& n : health.notices) notices += n + "\n";
  EXPECT_NE(notices.find("'garbage'"), std::string::npos) << notices;
  EXPECT_NE(notices.find("creation time"), std::string::npos) << notices;
  EXPECT_NE(notices.find(a), std::string::npos) << notices;
  // The row without a file is a damaged session; a and b serve.
  ASSERT_EQ(health.damaged.size(), 1u);
  EXPECT_EQ(health.damaged[0].name, "ghost");
  EXPECT_NE(health.damaged[0].reason.find("missing"), std::string::npos);
  EXPECT_TRUE(manager->Get("a").ok());
  EXPECT_TRUE(manager->Get("b").ok());
}

TEST(StoreTest, ADeletionCutShortIsFinishedAtStart) {
  const std::string dir = TestDir();
  auto [a, b] = MakeTwoSessions(dir);
  // What Delete leaves when it stops after marking the file.
  fs::rename(SessionFile(dir, a), SessionFile(dir, a) + ".deleted");
  {
    auto manager = OpenManager(dir);
    ASSERT_EQ(manager->List().size(), 1u);
    EXPECT_TRUE(manager->Health().intact());
  }
  EXPECT_FALSE(fs::exists(SessionFile(dir, a) + ".deleted"));
}

TEST(StoreTest, SnapshotsKeepTheJournalShortAndTheStateExact) {
  const std::string dir = TestDir();
  SessionManager::Options options;
  options.data_dir = dir;
  options.store.snapshot_every_deltas = 4;
  options.store.snapshot_chunk_points = 50;
  PointSet expected;
  std::string id;
  {
    auto manager = SessionManager::Open(options);
    ASSERT_TRUE(manager.ok());
    auto s = (*manager)->Create("a", FullLattice(6));
    ASSERT_TRUE(s.ok());
    id = (*s)->id();
    for (PointId p = 0; p < 40; ++p) {
      ASSERT_TRUE((*s)->Apply(RemoveEdit({p * 2})).ok());
      if (p % 10 == 9) (*manager)->DrainMaintenance();
    }
    (*manager)->DrainMaintenance();
    expected = (*s)->Snapshot().first;
    absl::StatusOr<std::size_t> rows = (*manager)->StoreOf(id)->JournalRows();
    ASSERT_TRUE(rows.ok());
    EXPECT_LE(*rows, 40u);  // the undo stack keeps its rows; none beyond it
  }
  auto manager = SessionManager::Open(options);
  ASSERT_TRUE(manager.ok());
  auto s = (*manager)->Get(id);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ((*s)->version(), 40u);
  EXPECT_TRUE(SamePoints((*s)->Snapshot().first, expected));
  for (int i = 0; i < 40; ++i) ASSERT_TRUE((*s)->Undo().ok()) << i;
  EXPECT_TRUE(SamePoints((*s)->Snapshot().first, FullLattice(6)));
}

TEST(StoreTest, BackupIsAStoreOfItsOwn) {
  const std::string dir = TestDir();
  const std::string copy = dir + "-backup";
  PointSet expected;
  {
    auto manager = OpenManager(dir);
    auto a = manager->Create("a", FullLattice(5));
    ASSERT_TRUE(a.ok());
    for (PointId p = 0; p < 5; ++p) ASSERT_TRUE((*a)->Apply(RemoveEdit({p})).ok());
    ASSERT_TRUE(manager->Create("b", FullLattice(3)).ok());
    expected = (*a)->Snapshot().first;
    std::vector<DamagedSession> skipped;
    ASSERT_TRUE(manager->Backup(copy, &skipped).ok());
    EXPECT_TRUE(skipped.empty());
    // The running store is not disturbed.
    ASSERT_TRUE((*a)->Apply(RemoveEdit({10})).ok());
    EXPECT_EQ(manager->Backup(copy, &skipped).code(), absl::StatusCode::kFailedPrecondition);
  }
  auto manager = OpenManager(copy);
  EXPECT_TRUE(manager->Health().intact());
  ASSERT_EQ(manager->List().size(), 2u);
  auto a = manager->Get("a");
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ((*a)->version(), 5u);
  EXPECT_TRUE(SamePoints((*a)->Snapshot().first, expected));
  fs::remove_all(copy);
}

// Journal compaction is off the edit path: the snapshot is written by the maintenance thread
// from the committed version, a row per transaction, and edits commit between its rows. The
// writer is held after its first row until five more edits have committed.
TEST(StoreTest, EditsCommitWhileASnapshotIsWritten) {
  const std::string dir = TestDir();
  SessionManager::Options options;
  options.data_dir = dir;
  options.store.snapshot_every_deltas = 2;
  options.store.snapshot_chunk_points = 8;  // 125 points: 16 chunks of 6 columns
  std::mutex mu;
  std::condition_variable cv;
  bool writing = false;   // the snapshot writer waits after its first row
  bool released = false;  // the test let it go on
  bool on_edit_path = false;
  int rows = 0;
  const std::thread::id editor = std::this_thread::get_id();
  options.store.after_snapshot_row = [&] {
    std::unique_lock lock(mu);
    if (std::this_thread::get_id() == editor) {
      on_edit_path = true;
      return;
    }
    if (++rows != 1) return;
    writing = true;
    cv.notify_all();
    // Bounded, so that a snapshot written under the session's locks fails the test below
    // instead of hanging it.
    cv.wait_for(lock, std::chrono::seconds(30), [&] { return released; });
    writing = false;
  };
  std::string id;
  PointSet expected;
  {
    auto manager = SessionManager::Open(options);
    ASSERT_TRUE(manager.ok()) << manager.status();
    auto s = (*manager)->Create("a", FullLattice(5));
    ASSERT_TRUE(s.ok());
    id = (*s)->id();
    ASSERT_TRUE((*s)->Apply(RemoveEdit({0})).ok());
    ASSERT_TRUE((*s)->Apply(RemoveEdit({1})).ok());  // the snapshot of version 2 is due
    {
      std::unique_lock lock(mu);
      cv.wait_for(lock, std::chrono::seconds(30), [&] { return writing || on_edit_path; });
      ASSERT_TRUE(writing) << "no snapshot is being written on another thread";
    }
    for (PointId p = 2; p < 7; ++p) {
      ASSERT_TRUE((*s)->Apply(RemoveEdit({p})).ok());
      std::lock_guard lock(mu);
      EXPECT_TRUE(writing) << "version " << p + 1 << " committed after the snapshot";
    }
    {
      std::lock_guard lock(mu);
      released = true;
    }
    cv.notify_all();
    (*manager)->DrainMaintenance();
    EXPECT_FALSE(on_edit_path);
    EXPECT_GT(rows, 1);
    expected = (*s)->Snapshot().first;
  }
  // Recovered from the snapshot of version 2 and the journal above it.
  options.store.after_snapshot_row = nullptr;
  auto manager = SessionManager::Open(options);
  ASSERT_TRUE(manager.ok());
  EXPECT_TRUE((*manager)->Health().intact());
  auto s = (*manager)->Get(id);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ((*s)->version(), 7u);
  EXPECT_TRUE(SamePoints((*s)->Snapshot().first, expected));
  for (int i = 0; i < 7; ++i) ASSERT_TRUE((*s)->Undo().ok()) << i;
  EXPECT_TRUE(SamePoints((*s)->Snapshot().first, FullLattice(5)));
}

// A backup taken while another thread edits is one committed version of each session, and a
// store that serves and takes edits of its own.
TEST(StoreTest, BackupWhileEditsGoOnIsConsistent) {
  const std::string dir = TestDir();
  const std::string copy = dir + "-backup";
  auto manager = OpenManager(dir);
  auto a = manager->Create("a", FullLattice(6));
  ASSERT_TRUE(a.ok());
  ASSERT_TRUE(manager->Create("b", FullLattice(3)).ok());
  std::mutex mu;
  std::vector<PointSet> at_version = {FullLattice(6)};  // index: version
  std::atomic<std::uint64_t> committed{0};
  std::thread editor([&] {
    for (PointId p = 0; p < 150; ++p) {
      ASSERT_TRUE((*a)->Apply(RemoveEdit({p})).ok());
      PointSet points = (*a)->Snapshot().first;
      std::lock_guard lock(mu);
      at_version.push_back(std::move(points));
      committed = at_version.size() - 1;
    }
  });
  while (committed.load() < 20) std::this_thread::yield();
  const std::uint64_t before = committed.load();
  std::vector<DamagedSession> skipped;
  const absl::Status backup = manager->Backup(copy, &skipped);
  const std::uint64_t after = (*a)->version();
  editor.join();
  ASSERT_TRUE(backup.ok()) << backup;
  EXPECT_TRUE(skipped.empty());
  manager.reset();
  auto restored = OpenManager(copy);
  EXPECT_TRUE(restored->Health().intact());
  ASSERT_EQ(restored->List().size(), 2u);
  auto s = restored->Get("a");
  ASSERT_TRUE(s.ok()) << s.status();
  const std::uint64_t version = (*s)->version();
  EXPECT_GE(version, before);
  EXPECT_LE(version, after);
  EXPECT_TRUE(SamePoints((*s)->Snapshot().first, at_version[version]));
  ASSERT_TRUE((*s)->Apply(RemoveEdit({200})).ok());
  ASSERT_TRUE((*s)->Undo().ok());
  ASSERT_TRUE((*s)->Undo().ok());
  EXPECT_TRUE(SamePoints((*s)->Snapshot().first, at_version[version - 1]));
  fs::remove_all(copy);
}

// A damaged session is named and left out of the copy, its catalog row too: the copy starts
// intact.
TEST(StoreTest, BackupLeavesDamagedSessionsOut) {
  const std::string dir = TestDir();
  const std::string copy = dir + "-backup";
  auto [a, b] = MakeTwoSessions(dir);
  fs::resize_file(SessionFile(dir, a), 0);
  {
    auto manager = OpenManager(dir);
    std::vector<DamagedSession> skipped;
    ASSERT_TRUE(manager->Backup(copy, &skipped).ok());
    ASSERT_EQ(skipped.size(), 1u);
    EXPECT_EQ(skipped[0].id, a);
    EXPECT_NE(skipped[0].reason.find("0 bytes"), std::string::npos) << skipped[0].reason;
  }
  EXPECT_FALSE(fs::exists(SessionFile(copy, a)));
  auto restored = OpenManager(copy);
  EXPECT_TRUE(restored->Health().intact());
  ASSERT_EQ(restored->List().size(), 1u);
  auto s = restored->Get("b");
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ((*s)->version(), 2u);
  fs::remove_all(copy);
}

// --- Migration from the single-file layout ----------------------------------------------------

// The tables of the single-file store (layout 1), as earlier versions wrote them.
constexpr const char* kOldTables = R"sql(
CREATE TABLE store_meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
INSERT INTO store_meta VALUES('schema_version', '1');
CREATE TABLE sessions(id TEXT PRIMARY KEY, name TEXT NOT NULL UNIQUE,
  created_unix_ms INTEGER NOT NULL, version INTEGER NOT NULL, points INTEGER NOT NULL,
  bounds BLOB NOT NULL, schema BLOB NOT NULL, undo_depth INTEGER NOT NULL DEFAULT 0,
  redo_depth INTEGER NOT NULL DEFAULT 0, snapshot_version INTEGER NOT NULL,
  journal_count INTEGER NOT NULL DEFAULT 0, journal_bytes INTEGER NOT NULL DEFAULT 0);
CREATE TABLE snapshots(session_id TEXT NOT NULL, version INTEGER NOT NULL,
  column_name TEXT NOT NULL, chunk INTEGER NOT NULL, data BLOB NOT NULL,
  checksum INTEGER NOT NULL, PRIMARY KEY(session_id, column_name, chunk));
CREATE TABLE journal(session_id TEXT NOT NULL, version INTEGER NOT NULL, tool TEXT NOT NULL,
  client TEXT NOT NULL, stack INTEGER NOT NULL, data BLOB NOT NULL, checksum INTEGER NOT NULL,
  PRIMARY KEY(session_id, version));
CREATE TABLE selections(session_id TEXT NOT NULL, client TEXT NOT NULL, ids BLOB NOT NULL,
  checksum INTEGER NOT NULL, PRIMARY KEY(session_id, client));
)sql";

// Inserts a row of blobs with their checksums through a prepared statement.
void InsertRow(sqlite3* db, const std::string& sql, const std::vector<std::string>& texts,
               const std::vector<std::int64_t>& ints, const std::string& blob) {
  sqlite3_stmt* stmt = nullptr;
  ASSERT_EQ(sqlite3_prepare_v2(db, sql.c_str(), -1, &stmt, nullptr), SQLITE_OK) << sql;
  int i = 1;
  for (const std::string& t : texts) sqlite3_bind_text(stmt, i++, t.c_str(), -1, SQLITE_TRANSIENT);
  for (std::int64_t v : ints) sqlite3_bind_int64(stmt, i++, v);
  sqlite3_bind_blob(stmt, i++, blob.data(), static_cast<int>(blob.size()), SQLITE_TRANSIENT);
  sqlite3_bind_int64(stmt, i, static_cast<std::int64_t>(Checksum(blob)));
  ASSERT_EQ(sqlite3_step(stmt), SQLITE_DONE) << sqlite3_errmsg(db);
  sqlite3_finalize(stmt);
}

TEST(StoreTest, MigratesTheSingleFileStore) {
  const std::string dir = TestDir();
  const PointSet points = FullLattice(4);  // ids 0..63
  // Version 2: erase 5 (on the undo stack), erase 6 (on the undo stack).
  std::vector<Delta> deltas;
  PointSet after = points;
  for (PointId id : {5u, 6u}) {
    absl::StatusOr<Delta> d = MakeDelta(after, RemoveEdit({id}));
    ASSERT_TRUE(d.ok());
    d->version = deltas.size() + 1;
    ASSERT_TRUE(ApplyDelta(*d, &after).ok());
    deltas.push_back(*d);
  }
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open((fs::path(dir) / "scanclean.db").c_str(), &db), SQLITE_OK);
    ASSERT_EQ(sqlite3_exec(db, kOldTables, nullptr, nullptr, nullptr), SQLITE_OK);
    SessionSummary summary;
    summary.has_normals = summary.has_colors = summary.has_radii = true;
    InsertRow(db,
              "INSERT INTO sessions VALUES('s-0000000000aa', 'old', 17, 2, 62, "
              "zeroblob(48), ?, 2, 0, 0, 2, 99)",
              {}, {}, store::EncodeSchema(summary));
    const std::shared_ptr<const PointSnapshot> snap = PointSnapshot::Of(points);
    const std::string sql = "INSERT INTO snapshots VALUES('s-0000000000aa', 0, ?, 0, ?, ?)";
    InsertRow(db, sql, {"meta"}, {}, store::EncodeSnapshotMeta(*snap));
    std::string ids, positions, normals, colors, radii;
    for (Slot s = 0; s < points.slot_count(); ++s) {
      AppendValue(points.id(s), &ids);
      AppendValue(points.positions()[s], &positions);
      AppendValue(points.normals()[s], &normals);
      AppendValue(points.colors()[s], &colors);
      AppendValue(points.radii()[s], &radii);
    }
    InsertRow(db, sql, {"ids"}, {}, ids);
    InsertRow(db, sql, {"positions"}, {}, positions);
    InsertRow(db, sql, {"normals"}, {}, normals);
    InsertRow(db, sql, {"colors"}, {}, colors);
    InsertRow(db, sql, {"radii"}, {}, radii);
    for (const Delta& d : deltas) {
      InsertRow(db, "INSERT INTO journal VALUES('s-0000000000aa', ?, 'erase', 'cli', 1, ?, ?)", {},
                {static_cast<std::int64_t>(d.version)}, EncodeDelta(d));
    }
    std::string selected;
    for (PointId id : {1u, 2u}) AppendValue(id, &selected);
    InsertRow(db, "INSERT INTO selections VALUES('s-0000000000aa', 'cli', ?, ?)", {}, {}, selected);
    sqlite3_close(db);
  }
  {
    auto manager = OpenManager(dir);
    EXPECT_TRUE(manager->Health().intact());
    ASSERT_EQ(manager->List().size(), 1u);
    auto s = manager->Get("old");
    ASSERT_TRUE(s.ok()) << s.status();
    EXPECT_EQ((*s)->id(), "s-0000000000aa");
    EXPECT_EQ((*s)->version(), 2u);
    EXPECT_TRUE(SamePoints((*s)->Snapshot().first, after));
    EXPECT_EQ((*s)->GetSelection("cli").size(), 2u);
    ASSERT_TRUE((*s)->Undo().ok());
    ASSERT_TRUE((*s)->Undo().ok());
    EXPECT_TRUE(SamePoints((*s)->Snapshot().first, points));
  }
  EXPECT_FALSE(fs::exists(fs::path(dir) / "scanclean.db"));
  EXPECT_TRUE(fs::exists(fs::path(dir) / "scanclean.db.migrated"));
  EXPECT_FALSE(fs::exists(fs::path(dir) / "migrating"));
  // A second start does not migrate again.
  auto manager = OpenManager(dir);
  auto s = manager->Get("old");
  ASSERT_TRUE(s.ok());
  EXPECT_EQ((*s)->version(), 4u);
}

}  // namespace
}  // namespace scanclean
