// Session: one scan being cleaned — the only mutator of its points (DESIGN.md §5).
#ifndef SCANCLEAN_SERVER_SESSION_SESSION_H_
#define SCANCLEAN_SERVER_SESSION_SESSION_H_

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/statusor.h"
#include "server/core/brush.h"
#include "server/core/edit.h"
#include "server/core/hash_grid.h"
#include "server/core/point_set.h"
#include "server/core/point_snapshot.h"
#include "server/core/point_view.h"
#include "server/core/selection.h"

namespace scanclean {

class OutlierCache;
class SessionStore;
class StoreMaintenance;
struct RecoveredSession;

// Read-only view handed to tools (points, live hash grid, the caller's selection).
using SessionView = PointView;

// What a committed edit (tool, undo or redo) reports to its caller.
struct ApplyResult {
  std::uint64_t version = 0;  // version after the edit (unchanged if the edit was empty)
  std::size_t removed = 0;
  std::size_t changed = 0;
  std::size_t added = 0;
  std::size_t points = 0;     // live points after the edit
  double milliseconds = 0.0;  // tool + apply + store
  // The tool's counters (Edit::stats), e.g. the smoother's "projected"; empty for undo/redo.
  std::map<std::string, double> stats;
};

enum class SelectOp { kAdd, kSubtract };

// Summary of a session for listings.
struct SessionSummary {
  std::string id;
  std::string name;
  std::uint64_t version = 0;
  std::size_t points = 0;
  Eigen::AlignedBox3d world_bounds;
  std::vector<AttributeSpec> attributes;
  bool has_normals = false;
  bool has_colors = false;
  bool has_radii = false;
  std::size_t undo_depth = 0;
  std::size_t redo_depth = 0;
  // Non-empty for a session the store cannot serve: what is damaged and what is lost
  // (SessionManager::List; such a session answers DATA_LOSS).
  std::string damage;
};

// The last committed version of a session, immutable: what readers that must not wait for the
// writer are served from (session info, exports, downloads, viewers' snapshots).
struct CommittedState {
  SessionSummary summary;  // summary.version is the version of `points`
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  std::shared_ptr<const PointSnapshot> points;
};

// Called after each committed delta, in version order, on the applying thread. Must not block
// and must not call back into the session's mutating methods.
using DeltaListener = std::function<void(const std::shared_ptr<const Delta>&)>;
using SubscriberId = std::uint64_t;

// Every mutation goes through Apply/ApplyTool/Undo/Redo, serialised by one writer lock, so a
// session has one edit order. Each non-empty committed edit bumps the version by one, goes to
// the history (undo/redo, bounded by a byte budget), to the delta log (a bounded window),
// to the store (durable before the call returns) and then to subscribers. Undo and redo are
// edits too: they produce new versions.
//
// Locks. The writer lock is held for a whole ApplyTool, tool included; the live points and grid
// are locked exclusively only while a commit writes the store and applies the delta in memory
// (milliseconds for a brush stroke). Read/ReadAt/SelectBrush take the live state shared, so
// they wait for a commit but never for a running tool. Committed(), Summary(), version(),
// Snapshot() and DeltasSince() read the last committed version and wait for neither.
class Session {
 public:
  struct Options {
    std::size_t history_budget_bytes = 512u << 20;    // undo history memory budget
    std::size_t delta_log_max_deltas = 1024;          // delta log window (count)
    std::size_t delta_log_budget_bytes = 256u << 20;  // delta log window (bytes)
    double compact_tombstone_ratio = 0.25;            // compact slots above this share
    // Edge of the session's hash grid cells as a multiple of EstimateCellSize (which gives
    // ~25 points per cell on a surface). Brush queries visit O((brush / cell)^3) cells, so
    // larger cells make strokes cheaper and radius queries over the grid dearer.
    float grid_cell_factor = 2.0f;
  };

  // Creates a session over `points` at version `version`. `store` may be null (in memory);
  // else it already holds the session (SessionManager writes it). Journal snapshots and
  // checkpoints go to `maintenance` (run inline when null).
  // Both Create overloads store the slots in spatial order (Z-order of the grid cells, see
  // SpatialSlotOrder) before building the grid; ids never change, so the slot of a point in
  // the session is not its index in the input.
  static std::unique_ptr<Session> Create(std::string id, std::string name, PointSet points,
                                         std::uint64_t version, std::shared_ptr<SessionStore> store,
                                         const Options& options,
                                         StoreMaintenance* maintenance = nullptr);
  static std::unique_ptr<Session> Create(std::string id, std::string name, PointSet points,
                                         std::uint64_t version = 0,
                                         std::shared_ptr<SessionStore> store = nullptr);
  // Resumes a session recovered from `store` (points, version, history and selections).
  static std::unique_ptr<Session> Create(RecoveredSession state,
                                         std::shared_ptr<SessionStore> store,
                                         const Options& options,
                                         StoreMaintenance* maintenance = nullptr);
  ~Session();

  const std::string& id() const;
  const std::string& name() const;
  // The last committed version (never waits for the writer).
  std::shared_ptr<const CommittedState> Committed() const;
  std::uint64_t version() const;
  SessionSummary Summary() const;

  // Validates and commits `edit` (`tool` and `client` are recorded in the journal).
  absl::StatusOr<ApplyResult> Apply(const Edit& edit, std::string_view tool = "edit",
                                    std::string_view client = "");
  // Runs `tool_fn` on the current state under the writer lock and commits the Edit it returns,
  // so that no other edit can interleave between reading and applying. Readers of the
  // committed version and of the live state are not held up while the tool runs.
  using ToolFn = std::function<absl::StatusOr<Edit>(const SessionView&)>;
  absl::StatusOr<ApplyResult> ApplyTool(std::string_view tool, std::string_view client,
                                        const ToolFn& tool_fn);
  // Undo/redo the last edit; FailedPrecondition when there is nothing to undo/redo.
  absl::StatusOr<ApplyResult> Undo(std::string_view client = "");
  absl::StatusOr<ApplyResult> Redo(std::string_view client = "");

  // Calls `fn(view)` on the live state (with its hash grid) under a shared lock, with the
  // caller's selection; waits for a commit in progress, not for a running tool.
  void Read(std::string_view client, const std::function<void(const SessionView&)>& fn) const;
  // The same, with the version the view is at.
  void ReadAt(std::string_view client,
              const std::function<void(const SessionView&, std::uint64_t version)>& fn) const;
  // Raw outlier scores of recent classifications (server/session/outlier_cache.h). Each
  // committed edit carries or drops its entries; use it under Read/ReadAt or in ApplyTool.
  OutlierCache& outlier_cache() const;
  // Order of the live points in a Snapshot.
  enum class SnapshotOrder {
    kIds,    // ascending ids: a scan not edited yet comes back in the order of its file
    kSlots,  // the session's own slot order (spatial, SpatialSlotOrder): a plain copy
  };
  // A copy of the committed points and their version (a consistent snapshot), compacted.
  // kIds, for anything that feeds a file (export, download), gathers every column once in id
  // order; kSlots, for viewers that key points by id (Watch), copies the columns as they are,
  // which for a spatially ordered session avoids reading them at random. Made from
  // Committed().points, without any of the session's locks.
  std::pair<PointSet, std::uint64_t> Snapshot(SnapshotOrder order = SnapshotOrder::kIds) const;

  // Per-client selections (not versioned, not journaled).
  absl::StatusOr<std::size_t> SelectBrush(std::string_view client, const Brush& brush, SelectOp op);
  std::size_t ClearSelection(std::string_view client);
  std::size_t InvertSelection(std::string_view client);
  Selection GetSelection(std::string_view client) const;

  // Deltas with version > from_version, oldest first. Returns false when the log no longer
  // holds all of them (the caller must resync from a snapshot).
  bool DeltasSince(std::uint64_t from_version,
                   std::vector<std::shared_ptr<const Delta>>* out) const;

  SubscriberId Subscribe(DeltaListener listener);
  void Unsubscribe(SubscriberId id);

  // Bytes held by points, grid, history, delta log, selections, outlier scores and the
  // committed snapshot (its chunks counted in full).
  std::size_t MemoryBytes() const;

  // Journals the session's later edits in `store`, which holds the session as it is now
  // (SessionManager writes a new session's file from Committed() and then attaches it).
  // Before the session is shared.
  void AttachStore(std::shared_ptr<SessionStore> store, StoreMaintenance* maintenance);
  // The store, or null (in memory, or closed).
  std::shared_ptr<SessionStore> store() const;

  // Detaches the session from its store (the session was deleted or its manager closed):
  // later edits and selection changes fail with FailedPrecondition; reads still work.
  void Close();
  // Close() was called (waits for a commit in progress).
  bool closed() const;

  class Impl;

 private:
  explicit Session(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_SESSION_SESSION_H_
