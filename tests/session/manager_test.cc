#include <gtest/gtest.h>
#include <sqlite3.h>

#include <filesystem>
#include <regex>

#include "server/session/session_manager.h"
#include "server/session/session_store.h"
#include "server/tools/registry.h"
#include "tests/session/session_test_util.h"

namespace scanclean {
namespace {

using testing::AddEdit;
using testing::FullLattice;
using testing::MoveEdit;
using testing::RemoveEdit;
using testing::TestDir;

std::unique_ptr<SessionManager> OpenManager(const std::string& dir,
                                            SessionStore::Options store = {}) {
  SessionManager::Options options;
  options.data_dir = dir;
  options.store = store;
  absl::StatusOr<std::unique_ptr<SessionManager>> manager = SessionManager::Open(options);
  EXPECT_TRUE(manager.ok()) << manager.status();
  return manager.ok() ? *std::move(manager) : nullptr;
}

absl::StatusOr<ApplyResult> RunStep(Session& session, std::string_view step,
                                    std::string_view client = "cli") {
  absl::StatusOr<ToolRequest> request = ParseToolStep(step);
  if (!request.ok()) return request.status();
  return session.ApplyTool(request->tool, client,
                           [&](const SessionView& view) { return RunTool(*request, view); });
}

// Runs `sql` (which must change something) on the SQLite file `path`.
void RunSql(const std::filesystem::path& path, const std::string& sql) {
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  char* error = nullptr;
  ASSERT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &error), SQLITE_OK) << error;
  EXPECT_GT(sqlite3_changes(db), 0);
  sqlite3_close(db);
}

// Runs `sql` (which must change something) on the file of session `id` under `dir`.
void CorruptSession(const std::string& dir, const std::string& id, const std::string& sql) {
  RunSql(std::filesystem::path(dir) / "sessions" / (id + ".db"), sql);
}

TEST(SessionManagerTest, InMemoryCreateGetListDelete) {
  absl::StatusOr<std::unique_ptr<SessionManager>> manager = SessionManager::Open({});
  ASSERT_TRUE(manager.ok());
  absl::StatusOr<std::shared_ptr<Session>> a = (*manager)->Create("scan", FullLattice(3));
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_TRUE(std::regex_match((*a)->id(), std::regex("s-[0-9a-f]{12}"))) << (*a)->id();
  EXPECT_EQ((*manager)->Create("scan", FullLattice(2)).status().code(),
            absl::StatusCode::kAlreadyExists);
  EXPECT_EQ((*manager)->Create("", FullLattice(2)).status().code(),
            absl::StatusCode::kInvalidArgument);
  absl::StatusOr<std::shared_ptr<Session>> b = (*manager)->Create("other", FullLattice(2));
  ASSERT_TRUE(b.ok());
  EXPECT_NE((*a)->id(), (*b)->id());
  EXPECT_EQ(*(*manager)->Get("scan"), *a);
  EXPECT_EQ(*(*manager)->Get((*b)->id()), *b);
  EXPECT_EQ((*manager)->Get("missing").status().code(), absl::StatusCode::kNotFound);
  std::vector<SessionSummary> list = (*manager)->List();
  ASSERT_EQ(list.size(), 2u);
  EXPECT_EQ(list[0].name, "scan");
  EXPECT_EQ(list[0].points, 27u);
  ASSERT_TRUE((*manager)->Delete("scan").ok());
  EXPECT_EQ((*manager)->Get("scan").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ((*manager)->Delete("scan").code(), absl::StatusCode::kNotFound);
  EXPECT_EQ((*manager)->List().size(), 1u);
  EXPECT_EQ((*a)->Apply(RemoveEdit({0})).status().code(), absl::StatusCode::kFailedPrecondition);
}

// Edits, history and selections survive a restart of the whole manager.
TEST(SessionManagerTest, StatePersistsAcrossReopen) {
  const std::string dir = TestDir();
  PointSet expected_points;
  PointSet after_undo_points;
  std::uint64_t version = 0;
  std::string id;
  Selection selection;
  const PointSet initial = FullLattice(8);
  {
    auto manager = OpenManager(dir);
    absl::StatusOr<std::shared_ptr<Session>> created = manager->Create("scan", FullLattice(8));
    ASSERT_TRUE(created.ok()) << created.status();
    Session& s = **created;
    id = s.id();
    ASSERT_TRUE(RunStep(s, "erase brush=box:1000.1,-1999.9,50.1,0.15,0.15,0.15").ok());
    ASSERT_TRUE(s.Apply(MoveEdit(s.Snapshot().first, {100, 101}, {0.0f, 0.0f, 1.0f})).ok());
    ASSERT_TRUE(s.Apply(AddEdit(initial, 5, {2, 2, 2})).ok());
    ASSERT_TRUE(RunStep(s, "radii k=4 scale=1.5").ok());
    ASSERT_TRUE(s.Undo("cli").ok());  // undo the radii change; redo stack has it
    Brush brush;
    brush.center = Eigen::Vector3d(1000.3, -1999.7, 50.3);
    brush.half_extents = {0.2, 0.2, 0.2};
    ASSERT_TRUE(s.SelectBrush("cli", brush, SelectOp::kAdd).ok());
    selection = s.GetSelection("cli");
    ASSERT_FALSE(selection.empty());
    std::tie(expected_points, version) = s.Snapshot();
    EXPECT_EQ(version, 5u);
    EXPECT_EQ(s.Summary().undo_depth, 3u);
    EXPECT_EQ(s.Summary().redo_depth, 1u);
    ASSERT_TRUE(s.Undo().ok());
    after_undo_points = s.Snapshot().first;
    ASSERT_TRUE(s.Redo().ok());
    EXPECT_TRUE(SamePoints(s.Snapshot().first, expected_points));
    version = s.version();
  }
  auto manager = OpenManager(dir);
  // The catalog lists the session without loading it.
  std::vector<SessionSummary> list = manager->List();
  ASSERT_EQ(list.size(), 1u);
  EXPECT_EQ(list[0].id, id);
  EXPECT_EQ(list[0].version, version);
  EXPECT_EQ(list[0].points, expected_points.size());
  EXPECT_EQ(list[0].undo_depth, 3u);
  EXPECT_EQ(list[0].redo_depth, 1u);
  EXPECT_TRUE(list[0].has_normals && list[0].has_colors && list[0].has_radii);
  EXPECT_TRUE(list[0].world_bounds.contains(Eigen::Vector3d(1000.5, -1999.5, 50.5)));

  absl::StatusOr<std::shared_ptr<Session>> s = manager->Get("scan");
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ((*s)->id(), id);
  EXPECT_EQ((*s)->version(), version);
  EXPECT_TRUE(SamePoints((*s)->Snapshot().first, expected_points));
  EXPECT_EQ((*s)->GetSelection("cli"), selection);
  EXPECT_EQ((*s)->Summary().undo_depth, 3u);
  EXPECT_EQ((*s)->Summary().redo_depth, 1u);
  // The restored history works: redo the radii change, undo everything back to the start.
  ASSERT_TRUE((*s)->Undo().ok());
  EXPECT_TRUE(SamePoints((*s)->Snapshot().first, after_undo_points));
  ASSERT_TRUE((*s)->Redo().ok());
  ASSERT_TRUE((*s)->Redo().ok());
  for (int i = 0; i < 4; ++i) ASSERT_TRUE((*s)->Undo().ok()) << i;
  EXPECT_TRUE(SamePoints((*s)->Snapshot().first, initial));
  EXPECT_EQ(manager->Create("scan", FullLattice(2)).status().code(),
            absl::StatusCode::kAlreadyExists);
  std::filesystem::remove_all(dir);
}

TEST(SessionManagerTest, JournalCompactionKeepsStateAndHistory) {
  const std::string dir = TestDir();
  SessionStore::Options store;
  store.snapshot_every_deltas = 3;
  store.snapshot_chunk_points = 100;  // several chunks per column
  const PointSet initial = FullLattice(8);
  PointSet expected;
  std::string id;
  {
    auto manager = OpenManager(dir, store);
    auto s = manager->Create("c", FullLattice(8));
    ASSERT_TRUE(s.ok());
    id = (*s)->id();
    // Each edit's snapshot (written in the background) is waited for, so that the journal
    // is compacted at exactly versions 3, 6, 9 and 12.
    for (PointId p = 0; p < 10; ++p) {
      ASSERT_TRUE((*s)->Apply(RemoveEdit({p * 7})).ok());
      manager->DrainMaintenance();
    }
    // Added points that get undone: their ids must stay issued after a snapshot.
    ASSERT_TRUE((*s)->Apply(AddEdit(initial, 3, {1, 1, 1})).ok());
    manager->DrainMaintenance();
    ASSERT_TRUE((*s)->Undo().ok());
    manager->DrainMaintenance();
    ASSERT_TRUE((*s)->Apply(RemoveEdit({1})).ok());  // clears redo; 13 versions
    manager->DrainMaintenance();
    expected = (*s)->Snapshot().first;
    absl::StatusOr<std::size_t> rows = manager->StoreOf(id)->JournalRows();
    ASSERT_TRUE(rows.ok());
    // Snapshots at versions 3, 6, 9 and 12; the add (v11, undone) left the history before
    // the snapshot at 12 and was dropped; the other 12 rows are on the undo stack (11) or
    // were on the redo stack at the snapshot (the undo at v12).
    EXPECT_EQ(*rows, 12u);
  }
  auto manager = OpenManager(dir, store);
  auto s = manager->Get(id);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ((*s)->version(), 13u);
  EXPECT_TRUE(SamePoints((*s)->Snapshot().first, expected));
  absl::StatusOr<ApplyResult> added = (*s)->Apply(AddEdit(initial, 1, {1, 1, 1}));
  ASSERT_TRUE(added.ok());
  const PointSet now = (*s)->Snapshot().first;
  EXPECT_FALSE(now.Contains(512u) || now.Contains(513u) || now.Contains(514u));
  EXPECT_TRUE(now.Contains(515u));  // fresh id, never reused
  ASSERT_TRUE((*s)->Undo().ok());
  for (int i = 0; i < 11; ++i) ASSERT_TRUE((*s)->Undo().ok()) << i;
  EXPECT_TRUE(SamePoints((*s)->Snapshot().first, initial));
  std::filesystem::remove_all(dir);
}

// The session keeps its slots in spatial order, the store snapshot of a new session is in
// import order and later snapshots are in the session's order: recovery (snapshot + journal
// replay by id) must give the same points, and exports stay in import (id) order.
TEST(SessionManagerTest, RecoveryAfterSpatialReorderGivesIdenticalPoints) {
  const std::string dir = TestDir();
  const PointSet input = testing::ShuffledSurface(40, 9);
  for (int snapshot_every : {1000, 2}) {
    SessionStore::Options store;
    store.snapshot_every_deltas = snapshot_every;  // never, or from the reordered points
    store.snapshot_chunk_points = 300;
    PointSet expected;
    std::vector<PointSet> history;  // the points before each undoable step
    const std::string name = "scan" + std::to_string(snapshot_every);
    {
      auto manager = OpenManager(dir, store);
      auto created = manager->Create(name, input);
      ASSERT_TRUE(created.ok()) << created.status();
      Session& s = **created;
      history.push_back(s.Snapshot().first);
      ASSERT_TRUE(RunStep(s, "erase brush=sphere:350000.1,5800000.1,120,0.06").ok());
      history.push_back(s.Snapshot().first);
      ASSERT_LT(history.back().size(), input.size());
      const std::vector<PointId> live = history.back().LiveIds();  // ascending
      ASSERT_GE(live.size(), 10u);
      ASSERT_TRUE(
          s.Apply(MoveEdit(history.back(), {live[0], live[5], live.back()}, {0.0f, 0.01f, 0.0f}))
              .ok());
      history.push_back(s.Snapshot().first);
      ASSERT_TRUE(s.Apply(AddEdit(input, 4, {0.2f, 0.2f, 0.3f})).ok());
      history.push_back(s.Snapshot().first);
      ASSERT_TRUE(s.Apply(RemoveEdit({live[1], live[2], 1600})).ok());
      history.push_back(s.Snapshot().first);
      ASSERT_TRUE(RunStep(s, "erase brush=sphere:350000.3,5800000.3,120.09,0.05").ok());
      expected = s.Snapshot().first;
      ASSERT_LT(expected.size(), history.back().size());
      ASSERT_EQ(s.version(), 5u);
    }
    auto manager = OpenManager(dir, store);
    auto s = manager->Get(name);
    ASSERT_TRUE(s.ok()) << s.status();
    testing::ExpectIdenticalSlots((*s)->Snapshot().first, expected);
    // The recovered session is spatially ordered too, and its grid matches its points.
    (*s)->Read("", [&](const SessionView& view) {
      std::size_t moved = 0;
      for (Slot slot = 0; slot < view.points.slot_count(); ++slot) {
        moved += view.points.id(slot) != slot ? 1 : 0;
      }
      EXPECT_GT(moved, view.points.size() / 2);
      std::size_t indexed = 0;
      view.grid.ForEachInBox(
          view.points,
          Eigen::AlignedBox3f(Eigen::Vector3f::Constant(-1e9f), Eigen::Vector3f::Constant(1e9f)),
          [&](Slot slot) { indexed += view.points.is_live(slot) ? 1 : 0; });
      EXPECT_EQ(indexed, view.points.size());
    });
    // Undo step by step through the recovered history.
    for (std::size_t i = history.size(); i-- > 0;) {
      ASSERT_TRUE((*s)->Undo().ok()) << i;
      testing::ExpectIdenticalSlots((*s)->Snapshot().first, history[i]);
    }
    testing::ExpectIdenticalSlots((*s)->Snapshot().first, input);
  }
  std::filesystem::remove_all(dir);
}

TEST(SessionManagerTest, SnapshotCorruptionIsDetected) {
  const std::string dir = TestDir();
  std::string id;
  {
    auto manager = OpenManager(dir);
    auto s = manager->Create("scan", FullLattice(4));
    ASSERT_TRUE(s.ok());
    id = (*s)->id();
  }
  CorruptSession(dir, id,
                 "UPDATE snapshots SET data = CAST(zeroblob(length(data)) AS BLOB) "
                 "WHERE column_name = 'positions'");
  auto manager = OpenManager(dir);
  ASSERT_EQ(manager->List().size(), 1u);  // the catalog is intact
  absl::StatusOr<std::shared_ptr<Session>> s = manager->Get("scan");
  EXPECT_EQ(s.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_NE(s.status().message().find("checksum"), std::string::npos) << s.status();
  EXPECT_NE(s.status().message().find("positions"), std::string::npos) << s.status();
  std::filesystem::remove_all(dir);
}

TEST(SessionManagerTest, JournalCorruptionIsDetected) {
  const std::string dir = TestDir();
  std::string id;
  {
    auto manager = OpenManager(dir);
    auto s = manager->Create("scan", FullLattice(4));
    ASSERT_TRUE(s.ok());
    id = (*s)->id();
    ASSERT_TRUE((*s)->Apply(RemoveEdit({1, 2})).ok());
  }
  CorruptSession(dir, id, "UPDATE journal SET checksum = checksum + 1 WHERE version = 1");
  auto manager = OpenManager(dir);
  absl::StatusOr<std::shared_ptr<Session>> s = manager->Get("scan");
  EXPECT_EQ(s.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_NE(s.status().message().find("journal entry 1"), std::string::npos) << s.status();
  std::filesystem::remove_all(dir);
}

TEST(SessionManagerTest, DeletePersists) {
  const std::string dir = TestDir();
  {
    auto manager = OpenManager(dir);
    ASSERT_TRUE(manager->Create("a", FullLattice(2)).ok());
    ASSERT_TRUE(manager->Create("b", FullLattice(2)).ok());
    ASSERT_TRUE(manager->Delete("a").ok());
  }
  auto manager = OpenManager(dir);
  ASSERT_EQ(manager->List().size(), 1u);
  EXPECT_EQ(manager->List()[0].name, "b");
  EXPECT_EQ(manager->Get("a").status().code(), absl::StatusCode::kNotFound);
  EXPECT_TRUE(manager->Create("a", FullLattice(2)).ok());  // the name is free again
  std::filesystem::remove_all(dir);
}

TEST(SessionManagerTest, EmptySessionRoundTrips) {
  const std::string dir = TestDir();
  {
    auto manager = OpenManager(dir);
    auto s = manager->Create("empty", PointSet());
    ASSERT_TRUE(s.ok()) << s.status();
    ASSERT_TRUE((*s)->Apply(AddEdit(PointSet(), 4, {0, 0, 0})).ok());
  }
  auto manager = OpenManager(dir);
  auto s = manager->Get("empty");
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ((*s)->Summary().points, 4u);
  EXPECT_EQ((*s)->version(), 1u);
  std::filesystem::remove_all(dir);
}

// A name must never be taken for another session's id: names of the form of an id are refused,
// and a lookup of an id-shaped string matches ids only — also for a store written before the
// refusal (a catalog row renamed here to the victim's id) and after a restart.
TEST(SessionManagerTest, NamesCannotImpersonateIds) {
  const std::string dir = TestDir();
  std::string victim, impostor;
  {
    std::unique_ptr<SessionManager> manager = OpenManager(dir);
    absl::StatusOr<std::shared_ptr<Session>> v = manager->Create("victim", FullLattice(3));
    ASSERT_TRUE(v.ok()) << v.status();
    victim = (*v)->id();
    EXPECT_EQ(manager->Create(victim, FullLattice(2)).status().code(),
              absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(manager->Create("s-ABCDEF012345", FullLattice(2)).status().code(),
              absl::StatusCode::kInvalidArgument);
    EXPECT_TRUE(manager->Create("s-abcdef01234", FullLattice(2)).ok());  // 11 digits: a name
    absl::StatusOr<std::shared_ptr<Session>> i = manager->Create("impostor", FullLattice(2));
    ASSERT_TRUE(i.ok());
    impostor = (*i)->id();
  }
  // The session file names its session, and the catalog is repaired from it: rename both.
  RunSql(std::filesystem::path(dir) / "catalog.db",
         "UPDATE sessions SET name='" + victim + "' WHERE id='" + impostor + "'");
  CorruptSession(dir, impostor, "UPDATE meta SET name='" + victim + "'");
  std::unique_ptr<SessionManager> manager = OpenManager(dir);
  // The impostor loaded first (by its id), then the victim's id asked for.
  ASSERT_TRUE(manager->Get(impostor).ok());
  absl::StatusOr<std::shared_ptr<Session>> found = manager->Get(victim);
  ASSERT_TRUE(found.ok()) << found.status();
  EXPECT_EQ((*found)->id(), victim);
  EXPECT_EQ((*found)->name(), "victim");
  absl::StatusOr<SessionRef> ref = manager->Resolve(victim);
  ASSERT_TRUE(ref.ok());
  EXPECT_EQ(ref->id, victim);
  ASSERT_TRUE(manager->Delete(victim).ok());
  // Gone: the id no longer finds anything, neither loaded nor in the catalog.
  EXPECT_EQ(manager->Get(victim).status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(manager->Delete(victim).code(), absl::StatusCode::kNotFound);
  EXPECT_TRUE(manager->Get(impostor).ok());
  // After another restart, with nothing loaded, the catalog lookup keeps to the same rule.
  manager.reset();
  manager = OpenManager(dir);
  EXPECT_EQ(manager->Get(victim).status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(manager->Resolve(victim).status().code(), absl::StatusCode::kNotFound);
  EXPECT_TRUE(manager->Get(impostor).ok());
}

TEST(SessionManagerTest, NamesWithControlCharactersAreRefused) {
  absl::StatusOr<std::unique_ptr<SessionManager>> manager = SessionManager::Open({});
  ASSERT_TRUE(manager.ok());
  for (const std::string& name :
       {std::string("a\nINFO session s-000000000000: deleted"), std::string("tab\tname"),
        std::string("esc\x1b[2J"), std::string("nul\0x", 5), std::string("del\x7f")}) {
    EXPECT_EQ((*manager)->Create(name, FullLattice(2)).status().code(),
              absl::StatusCode::kInvalidArgument);
  }
  EXPECT_TRUE((*manager)->Create("caf\xc3\xa9 scan #2", FullLattice(2)).ok());
}

}  // namespace
}  // namespace scanclean
