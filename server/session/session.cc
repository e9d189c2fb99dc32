#include "server/session/session.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <deque>
#include <map>
#include <mutex>
#include <shared_mutex>
#include <unordered_set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/core/cell_size.h"
#include "server/core/log_text.h"
#include "server/core/spatial_order.h"
#include "server/core/status_util.h"
#include "server/session/delta_codec.h"
#include "server/session/outlier_cache.h"
#include "server/session/session_store.h"
#include "server/session/store_maintenance.h"
#include "server/tools/scope.h"

namespace scanclean {
namespace {

using Clock = std::chrono::steady_clock;
using DeltaPtr = std::shared_ptr<const Delta>;

double MillisecondsSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

enum class Action { kEdit, kUndo, kRedo };

struct Entry {
  DeltaPtr delta;
  std::size_t bytes = 0;
};

Eigen::AlignedBox3d ToWorld(const Eigen::AlignedBox3f& local, const Eigen::Vector3d& origin) {
  if (local.isEmpty()) return Eigen::AlignedBox3d();
  return Eigen::AlignedBox3d(origin + local.min().cast<double>(),
                             origin + local.max().cast<double>());
}

float CellSizeFor(const PointSet& points, float factor) {
  const float cell = points.empty() ? 1.0f : EstimateCellSize(points) * factor;
  return std::isfinite(cell) && cell > 0.0f ? cell : 1.0f;
}

// Stores the slots in the Z-order of the grid's cells (SpatialSlotOrder), so that a brush
// reads a few compact ranges of the columns whatever the order of the import. Ids stay.
void OrderSlotsSpatially(PointSet* points, float cell_size) {
  const std::vector<Slot> order = SpatialSlotOrder(*points, cell_size);
  bool identity = order.size() == points->slot_count();
  for (std::size_t i = 0; identity && i < order.size(); ++i) identity = order[i] == i;
  if (identity) return;
  points->Permute(order).IgnoreError();  // a permutation of the live slots by construction
}

}  // namespace

class Session::Impl {
 public:
  Impl(std::string id, std::string name, PointSet points, std::uint64_t version,
       std::shared_ptr<SessionStore> store, const Options& options, StoreMaintenance* maintenance)
      : id_(std::move(id)),
        name_(std::move(name)),
        options_(options),
        store_(std::move(store)),
        maintenance_(maintenance),
        points_(std::move(points)),
        grid_(CellSizeFor(points_, options.grid_cell_factor)),
        version_(version) {
    OrderSlotsSpatially(&points_, grid_.cell_size());
    grid_.Build(points_);
    local_bounds_ = points_.LocalBounds();
    Publish(PointSnapshot::Of(points_));
  }

  // Mutation (callers hold writer_mu_; the commit takes mu_ exclusively for the store write
  // and the in-memory apply).
  absl::StatusOr<ApplyResult> ApplyEditLocked(const Edit& edit, std::string_view tool,
                                              std::string_view client, Clock::time_point start);
  absl::StatusOr<ApplyResult> CommitLocked(Delta delta, Action action, std::string_view tool,
                                           std::string_view client, Clock::time_point start);
  // Plans the history change of committing `bytes` of delta by `action` (see CommitLocked).
  struct HistoryPlan;
  HistoryPlan PlanHistory(Action action, std::size_t bytes) const;
  void ApplyHistoryPlan(const HistoryPlan& plan, Action action, const DeltaPtr& delta,
                        std::size_t bytes);
  // Writes the delta to the store; false (and `*status` set) when that failed.
  absl::Status JournalLocked(const Delta& d, const HistoryPlan& plan, std::string_view tool,
                             std::string_view client, bool* snapshot_due);
  // Applies the delta to points and grid; `touched` receives the slots it wrote.
  void UpdateGridAndPoints(const Delta& delta, std::vector<Slot>* touched);
  void TrimHistoryToBudget();
  // Publishes the committed version (under writer_mu_): the snapshot made from the live
  // points, the summary.
  void Publish(std::shared_ptr<const PointSnapshot> points);
  void NotifySubscribers(const DeltaPtr& delta);
  std::shared_ptr<const CommittedState> Committed() const;
  // Hands the store's background work due after a commit (a journal snapshot of the
  // committed version, a checkpoint) to the maintenance thread.
  void ScheduleStoreWork(bool snapshot_due);

  // Under writer_mu_ or mu_.
  SessionSummary SummaryLocked() const;
  std::shared_ptr<const Selection> SelectionOf(std::string_view client) const;
  absl::Status StoreSelection(std::string_view client, Selection selection);
  // Under mu_ (shared or exclusive).
  absl::Status CheckOpen() const {
    if (closed_) {
      return absl::FailedPreconditionError(
          absl::StrCat("session '", id_, "' is closed (deleted or its manager shut down)"));
    }
    return absl::OkStatus();
  }
  // Takes mu_ shared for the check (a holder of writer_mu_ before running a tool).
  absl::Status CheckOpenShared() const {
    std::shared_lock lock(mu_);
    return CheckOpen();
  }

  const std::string id_;
  const std::string name_;
  const Options options_;

  // Held by Apply/ApplyTool/Undo/Redo for the whole call: one edit order, and the live state
  // cannot change under a running tool. Taken before mu_.
  std::mutex writer_mu_;
  // The live state below. Written only under writer_mu_ *and* mu_ exclusively (the commit),
  // so a holder of writer_mu_ may read it without mu_.
  mutable std::shared_mutex mu_;
  // Null once closed (or in memory); changed under mu_ exclusively.
  std::shared_ptr<SessionStore> store_;
  StoreMaintenance* maintenance_;  // where snapshot writes and checkpoints run; null: inline
  bool closed_ = false;            // under mu_
  PointSet points_;
  HashGrid grid_;
  std::uint64_t version_;
  Eigen::AlignedBox3f local_bounds_;  // covers every live point; may be loose after erasures

  std::deque<Entry> undo_;  // back = most recent
  std::deque<Entry> redo_;
  std::size_t undo_bytes_ = 0;
  std::size_t redo_bytes_ = 0;

  mutable std::mutex log_mu_;  // the delta log (written inside the commit)
  std::deque<Entry> log_;
  std::size_t log_bytes_ = 0;

  mutable std::mutex committed_mu_;  // guards the pointer only; the state is immutable
  std::shared_ptr<const CommittedState> committed_;

  mutable std::mutex selections_mu_;
  std::map<std::string, std::shared_ptr<const Selection>, std::less<>> selections_;

  std::recursive_mutex subscribers_mu_;
  std::map<SubscriberId, std::shared_ptr<DeltaListener>> subscribers_;
  SubscriberId next_subscriber_ = 1;

  mutable OutlierCache outlier_cache_;  // carried or pruned by each commit (under mu_)
};

SessionSummary Session::Impl::SummaryLocked() const {
  SessionSummary s;
  s.id = id_;
  s.name = name_;
  s.version = version_;
  s.points = points_.size();
  s.world_bounds = ToWorld(local_bounds_, points_.origin());
  s.attributes = points_.attributes();
  s.has_normals = points_.has_normals();
  s.has_colors = points_.has_colors();
  s.has_radii = points_.has_radii();
  s.undo_depth = undo_.size();
  s.redo_depth = redo_.size();
  return s;
}

std::shared_ptr<const Selection> Session::Impl::SelectionOf(std::string_view client) const {
  static const auto* const kEmpty =
      new std::shared_ptr<const Selection>(std::make_shared<Selection>());
  std::lock_guard lock(selections_mu_);
  auto it = selections_.find(client);
  return it == selections_.end() ? *kEmpty : it->second;
}

// Caller holds selections_mu_.
absl::Status Session::Impl::StoreSelection(std::string_view client, Selection selection) {
  if (store_ != nullptr) {
    if (auto s = store_->SaveSelection(client, selection); !s.ok()) {
      spdlog::warn("session {} client {}: saving the selection failed: {}", id_, LogSafe(client),
                   std::string(s.message()));
      return s;
    }
  }
  auto shared = std::make_shared<const Selection>(std::move(selection));
  auto it = selections_.find(client);
  if (it == selections_.end()) {
    selections_.emplace(std::string(client), std::move(shared));
  } else {
    it->second = std::move(shared);
  }
  return absl::OkStatus();
}

absl::StatusOr<ApplyResult> Session::Impl::ApplyEditLocked(const Edit& edit, std::string_view tool,
                                                           std::string_view client,
                                                           Clock::time_point start) {
  if (edit.empty()) {
    ApplyResult result;
    result.version = version_;
    result.points = points_.size();
    result.milliseconds = MillisecondsSince(start);
    return result;
  }
  absl::StatusOr<Delta> delta = MakeDelta(points_, edit);
  if (!delta.ok()) {
    spdlog::debug("session {} tool {} client {}: edit rejected: {}", id_, tool, LogSafe(client),
                  std::string(delta.status().message()));
    return delta.status();
  }
  if (delta->empty()) {
    ApplyResult result;
    result.version = version_;
    result.points = points_.size();
    result.milliseconds = MillisecondsSince(start);
    return result;
  }
  return CommitLocked(*std::move(delta), Action::kEdit, tool, client, start);
}

void Session::Impl::UpdateGridAndPoints(const Delta& delta, std::vector<Slot>* touched) {
  touched->clear();
  touched->reserve(delta.point_count());
  for (PointId id : delta.removed.ids) touched->push_back(points_.SlotOf(id));
  const std::size_t removed_end = touched->size();
  absl::Status status = ApplyDelta(delta, &points_);
  if (!status.ok()) {
    // MakeDelta and the history guarantee a matching state; reaching this is a bug. Keep the
    // index consistent with whatever was applied and refuse further edits.
    spdlog::error("session {}: delta {} failed to apply: {}", id_, delta.version,
                  std::string(status.message()));
    grid_.Build(points_);
    local_bounds_ = points_.LocalBounds();
    closed_ = true;
    return;
  }
  for (std::size_t i = 0; i < removed_end; ++i) grid_.Erase((*touched)[i]);
  for (std::size_t i = 0; i < delta.changed_after.size(); ++i) {
    const Slot slot = points_.SlotOf(delta.changed_after.ids[i]);
    touched->push_back(slot);
    const Eigen::Vector3f& p = delta.changed_after.positions[i];
    if (p != delta.changed_before.positions[i]) {
      grid_.Move(slot, p);
      local_bounds_.extend(p);
    }
  }
  for (std::size_t i = 0; i < delta.added.size(); ++i) {
    // Restored points may return to their old (tombstoned) slot: ask the set.
    const Slot slot = points_.SlotOf(delta.added.ids[i]);
    touched->push_back(slot);
    grid_.Insert(slot, delta.added.positions[i]);
    local_bounds_.extend(delta.added.positions[i]);
  }
  if (points_.empty()) local_bounds_.setEmpty();
}

// The history change of one commit, planned before anything is written so that the store
// sees it in the same transaction and a failed write leaves everything as it was.
struct Session::Impl::HistoryPlan {
  HistoryChange change;
  std::size_t evict_undo = 0;  // oldest undo entries dropped for the budget
  std::size_t evict_redo = 0;
  std::size_t undo_depth = 0;  // stack depths after the commit
  std::size_t redo_depth = 0;
};

Session::Impl::HistoryPlan Session::Impl::PlanHistory(Action action, std::size_t bytes) const {
  HistoryPlan plan;
  HistoryChange& change = plan.change;
  std::size_t undo_keep = undo_.size();
  std::size_t redo_keep = redo_.size();
  std::size_t total = undo_bytes_ + redo_bytes_;
  switch (action) {
    case Action::kEdit:
      change.clear_redo = !redo_.empty();
      redo_keep = 0;
      total -= redo_bytes_;
      break;
    case Action::kUndo:
      --undo_keep;
      change.unstacked.push_back(undo_.back().delta->version);
      total -= undo_.back().bytes;
      break;
    case Action::kRedo:
      --redo_keep;
      change.unstacked.push_back(redo_.back().delta->version);
      total -= redo_.back().bytes;
      break;
  }
  const bool onto_undo = action != Action::kUndo;
  change.stack = onto_undo ? HistoryStack::kUndo : HistoryStack::kRedo;
  total += bytes;
  // Drop the oldest entries (undo first, then redo) while over budget.
  const std::size_t undo_len = undo_keep + (onto_undo ? 1 : 0);
  const std::size_t redo_len = redo_keep + (onto_undo ? 0 : 1);
  while (total > options_.history_budget_bytes && plan.evict_undo < undo_len) {
    if (plan.evict_undo < undo_keep) {
      total -= undo_[plan.evict_undo].bytes;
      change.unstacked.push_back(undo_[plan.evict_undo].delta->version);
    } else {
      total -= bytes;
      change.stack = HistoryStack::kNone;
    }
    ++plan.evict_undo;
  }
  while (total > options_.history_budget_bytes && plan.evict_redo < redo_len) {
    if (plan.evict_redo < redo_keep) {
      total -= redo_[plan.evict_redo].bytes;
      change.unstacked.push_back(redo_[plan.evict_redo].delta->version);
    } else {
      total -= bytes;
      change.stack = HistoryStack::kNone;
    }
    ++plan.evict_redo;
  }
  plan.undo_depth = undo_len - plan.evict_undo;
  plan.redo_depth = redo_len - plan.evict_redo;
  return plan;
}

void Session::Impl::ApplyHistoryPlan(const HistoryPlan& plan, Action action, const DeltaPtr& delta,
                                     std::size_t bytes) {
  switch (action) {
    case Action::kEdit:
      redo_.clear();
      redo_bytes_ = 0;
      break;
    case Action::kUndo:
      undo_bytes_ -= undo_.back().bytes;
      undo_.pop_back();
      break;
    case Action::kRedo:
      redo_bytes_ -= redo_.back().bytes;
      redo_.pop_back();
      break;
  }
  if (action != Action::kUndo) {
    undo_.push_back({delta, bytes});
    undo_bytes_ += bytes;
  } else {
    redo_.push_back({delta, bytes});
    redo_bytes_ += bytes;
  }
  for (std::size_t i = 0; i < plan.evict_undo; ++i) {
    undo_bytes_ -= undo_.front().bytes;
    undo_.pop_front();
  }
  for (std::size_t i = 0; i < plan.evict_redo; ++i) {
    redo_bytes_ -= redo_.front().bytes;
    redo_.pop_front();
  }
}

absl::Status Session::Impl::JournalLocked(const Delta& d, const HistoryPlan& plan,
                                          std::string_view tool, std::string_view client,
                                          bool* snapshot_due) {
  SessionSummary after = SummaryLocked();
  after.version = d.version;
  after.points = points_.size() - d.removed.size() + d.added.size();
  Eigen::AlignedBox3f bounds = local_bounds_;
  for (const auto& p : d.changed_after.positions) bounds.extend(p);
  for (const auto& p : d.added.positions) bounds.extend(p);
  if (after.points == 0) bounds.setEmpty();
  after.world_bounds = ToWorld(bounds, points_.origin());
  after.has_normals = (points_.has_normals() || (d.add_columns & kNormalColumn)) &&
                      !(d.drop_columns & kNormalColumn);
  after.has_colors =
      (points_.has_colors() || (d.add_columns & kColorColumn)) && !(d.drop_columns & kColorColumn);
  after.has_radii =
      (points_.has_radii() || (d.add_columns & kRadiusColumn)) && !(d.drop_columns & kRadiusColumn);
  after.undo_depth = plan.undo_depth;
  after.redo_depth = plan.redo_depth;
  absl::Status s = store_->AppendDelta(after, d, tool, client, plan.change, snapshot_due);
  if (!s.ok()) {
    spdlog::warn("session {} tool {} client {}: journaling version {} failed: {}", id_, tool,
                 LogSafe(client), d.version, std::string(s.message()));
  }
  return s;
}

absl::StatusOr<ApplyResult> Session::Impl::CommitLocked(Delta delta_in, Action action,
                                                        std::string_view tool,
                                                        std::string_view client,
                                                        Clock::time_point start) {
  delta_in.version = version_ + 1;
  const DeltaPtr delta = std::make_shared<const Delta>(std::move(delta_in));
  const Delta& d = *delta;
  const std::size_t bytes = DeltaMemoryBytes(d);
  const HistoryPlan plan = PlanHistory(action, bytes);

  bool snapshot_due = false;
  bool compacted = false;
  std::vector<Slot> touched;
  {
    std::unique_lock lock(mu_);
    if (auto s = CheckOpen(); !s.ok()) return s;
    if (store_ != nullptr) {
      if (auto s = JournalLocked(d, plan, tool, client, &snapshot_due); !s.ok()) return s;
    }
    UpdateGridAndPoints(d, &touched);
    if (closed_) {
      return absl::InternalError(
          absl::StrCat("session '", id_, "' failed to apply version ", d.version));
    }
    version_ = d.version;
    outlier_cache_.OnDelta(d);
    ApplyHistoryPlan(plan, action, delta, bytes);
    {
      std::lock_guard log_lock(log_mu_);
      log_.push_back({delta, bytes});
      log_bytes_ += bytes;
      while (!log_.empty() && (log_.size() > options_.delta_log_max_deltas ||
                               log_bytes_ > options_.delta_log_budget_bytes)) {
        log_bytes_ -= log_.front().bytes;
        log_.pop_front();
      }
    }
    // Squeeze tombstones out once they take too large a share (ids stay, slots change).
    if (points_.tombstone_ratio() > options_.compact_tombstone_ratio) {
      const std::size_t before = points_.slot_count();
      points_.Compact();
      grid_.Build(points_);
      local_bounds_ = points_.LocalBounds();
      compacted = true;
      spdlog::debug("session {} tool {}: compacted {} slots to {}", id_, tool, before,
                    points_.slot_count());
    }
  }
  // Still the only writer: the live state is stable without mu_.
  std::shared_ptr<const PointSnapshot> frozen = Committed()->points;
  frozen = compacted ? PointSnapshot::Of(points_) : frozen->Update(points_, touched);
  Publish(frozen);
  ScheduleStoreWork(snapshot_due);

  ApplyResult result;
  result.version = version_;
  result.removed = d.removed.size();
  result.changed = d.changed_after.size();
  result.added = d.added.size();
  result.points = points_.size();
  result.milliseconds = MillisecondsSince(start);
  spdlog::debug("session {} tool {} client {}: version {} (-{} ~{} +{}) {} points, {:.2f} ms", id_,
                tool, LogSafe(client), version_, result.removed, result.changed, result.added,
                result.points, result.milliseconds);
  NotifySubscribers(delta);
  return result;
}

void Session::Impl::Publish(std::shared_ptr<const PointSnapshot> points) {
  auto state = std::make_shared<CommittedState>();
  state->summary = SummaryLocked();
  state->origin = points_.origin();
  state->points = std::move(points);
  std::lock_guard lock(committed_mu_);
  committed_ = std::move(state);
}

std::shared_ptr<const CommittedState> Session::Impl::Committed() const {
  std::lock_guard lock(committed_mu_);
  return committed_;
}

void Session::Impl::ScheduleStoreWork(bool snapshot_due) {
  std::shared_ptr<SessionStore> store;
  {
    std::shared_lock lock(mu_);
    if (closed_ || store_ == nullptr) return;
    store = store_;
  }
  auto post = [this](std::function<void()> job) {
    if (maintenance_ != nullptr) {
      maintenance_->Post(std::move(job));
    } else {
      job();
    }
  };
  if (snapshot_due && store->ClaimSnapshot()) {
    // The committed version: immutable, so the write needs no lock of the session and edits
    // go on meanwhile. A failure only delays journal compaction.
    post([store, state = Committed()] {
      absl::Status s = store->WriteSnapshot(state->summary, *state->points);
      if (s.ok()) {
        spdlog::debug("session {}: snapshot at version {}", store->id(), state->summary.version);
      } else if (!absl::IsFailedPrecondition(s)) {
        spdlog::warn("session {}: snapshot at version {} failed: {}", store->id(),
                     state->summary.version, std::string(s.message()));
      }
      store->SnapshotDone();
    });
  }
  if (store->ClaimCheckpoint()) {
    post([store] {
      if (absl::Status s = store->Checkpoint(); !s.ok()) {
        spdlog::warn("session {}: checkpoint failed: {}", store->id(), std::string(s.message()));
      }
      store->CheckpointDone();
    });
  }
}

void Session::Impl::NotifySubscribers(const DeltaPtr& delta) {
  // In version order: we still hold the writer lock.
  std::lock_guard sub_lock(subscribers_mu_);
  if (subscribers_.empty()) return;
  std::vector<std::pair<SubscriberId, std::shared_ptr<DeltaListener>>> listeners(
      subscribers_.begin(), subscribers_.end());
  for (const auto& [sid, listener] : listeners) {
    if (subscribers_.contains(sid)) (*listener)(delta);
  }
}

void Session::Impl::TrimHistoryToBudget() {
  std::vector<std::uint64_t> dropped;
  while (undo_bytes_ + redo_bytes_ > options_.history_budget_bytes && !undo_.empty()) {
    dropped.push_back(undo_.front().delta->version);
    undo_bytes_ -= undo_.front().bytes;
    undo_.pop_front();
  }
  while (undo_bytes_ + redo_bytes_ > options_.history_budget_bytes && !redo_.empty()) {
    dropped.push_back(redo_.front().delta->version);
    redo_bytes_ -= redo_.front().bytes;
    redo_.pop_front();
  }
  if (!dropped.empty() && store_ != nullptr) {
    if (auto s = store_->UnstackHistory(dropped); !s.ok()) {
      spdlog::warn("session {}: trimming the stored history failed: {}", id_,
                   std::string(s.message()));
    }
  }
}

// --- Session -------------------------------------------------------------------------------

Session::Session(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Session::~Session() = default;

std::unique_ptr<Session> Session::Create(std::string id, std::string name, PointSet points,
                                         std::uint64_t version, std::shared_ptr<SessionStore> store,
                                         const Options& options, StoreMaintenance* maintenance) {
  auto impl = std::make_unique<Impl>(std::move(id), std::move(name), std::move(points), version,
                                     std::move(store), options, maintenance);
  spdlog::debug("session {}: opened '{}' with {} points at version {}", impl->id_,
                LogSafe(impl->name_), impl->points_.size(), version);
  return std::unique_ptr<Session>(new Session(std::move(impl)));
}

std::unique_ptr<Session> Session::Create(std::string id, std::string name, PointSet points,
                                         std::uint64_t version,
                                         std::shared_ptr<SessionStore> store) {
  return Create(std::move(id), std::move(name), std::move(points), version, std::move(store),
                Options{});
}

std::unique_ptr<Session> Session::Create(RecoveredSession state,
                                         std::shared_ptr<SessionStore> store,
                                         const Options& options, StoreMaintenance* maintenance) {
  auto impl = std::make_unique<Impl>(state.summary.id, state.summary.name, std::move(state.points),
                                     state.version, std::move(store), options, maintenance);
  for (auto& delta : state.undo) {
    const std::size_t bytes = DeltaMemoryBytes(*delta);
    impl->undo_bytes_ += bytes;
    impl->undo_.push_back({std::move(delta), bytes});
  }
  for (auto& delta : state.redo) {
    const std::size_t bytes = DeltaMemoryBytes(*delta);
    impl->redo_bytes_ += bytes;
    impl->redo_.push_back({std::move(delta), bytes});
  }
  impl->TrimHistoryToBudget();
  for (auto& [client, selection] : state.selections) {
    impl->selections_.emplace(client, std::make_shared<const Selection>(std::move(selection)));
  }
  impl->Publish(impl->Committed()->points);  // with the recovered history depths
  spdlog::debug("session {}: recovered '{}' at version {} ({} points, undo {}, redo {})", impl->id_,
                LogSafe(impl->name_), impl->version_, impl->points_.size(), impl->undo_.size(),
                impl->redo_.size());
  return std::unique_ptr<Session>(new Session(std::move(impl)));
}

const std::string& Session::id() const { return impl_->id_; }
const std::string& Session::name() const { return impl_->name_; }

std::shared_ptr<const CommittedState> Session::Committed() const { return impl_->Committed(); }

std::uint64_t Session::version() const { return impl_->Committed()->summary.version; }

SessionSummary Session::Summary() const { return impl_->Committed()->summary; }

absl::StatusOr<ApplyResult> Session::Apply(const Edit& edit, std::string_view tool,
                                           std::string_view client) {
  const auto start = Clock::now();
  std::lock_guard lock(impl_->writer_mu_);
  if (auto s = impl_->CheckOpenShared(); !s.ok()) return s;
  return impl_->ApplyEditLocked(edit, tool, client, start);
}

absl::StatusOr<ApplyResult> Session::ApplyTool(std::string_view tool, std::string_view client,
                                               const ToolFn& tool_fn) {
  const auto start = Clock::now();
  std::lock_guard lock(impl_->writer_mu_);
  if (auto s = impl_->CheckOpenShared(); !s.ok()) return s;
  const std::shared_ptr<const Selection> selection = impl_->SelectionOf(client);
  const SessionView view{impl_->points_, impl_->grid_, *selection};
  absl::StatusOr<Edit> edit = tool_fn(view);
  if (!edit.ok()) {
    spdlog::debug("session {} tool {} client {}: {}", impl_->id_, tool, LogSafe(client),
                  edit.status().ToString());
    return edit.status();
  }
  absl::StatusOr<ApplyResult> result = impl_->ApplyEditLocked(*edit, tool, client, start);
  if (result.ok()) result->stats = std::move(edit->stats);
  return result;
}

absl::StatusOr<ApplyResult> Session::Undo(std::string_view client) {
  const auto start = Clock::now();
  std::lock_guard lock(impl_->writer_mu_);
  if (auto s = impl_->CheckOpenShared(); !s.ok()) return s;
  if (impl_->undo_.empty()) {
    return absl::FailedPreconditionError(
        absl::StrCat("session '", impl_->id_, "': nothing to undo"));
  }
  return impl_->CommitLocked(InvertDelta(*impl_->undo_.back().delta), Action::kUndo, "undo", client,
                             start);
}

absl::StatusOr<ApplyResult> Session::Redo(std::string_view client) {
  const auto start = Clock::now();
  std::lock_guard lock(impl_->writer_mu_);
  if (auto s = impl_->CheckOpenShared(); !s.ok()) return s;
  if (impl_->redo_.empty()) {
    return absl::FailedPreconditionError(
        absl::StrCat("session '", impl_->id_, "': nothing to redo"));
  }
  return impl_->CommitLocked(InvertDelta(*impl_->redo_.back().delta), Action::kRedo, "redo", client,
                             start);
}

void Session::Read(std::string_view client,
                   const std::function<void(const SessionView&)>& fn) const {
  std::shared_lock lock(impl_->mu_);
  const std::shared_ptr<const Selection> selection = impl_->SelectionOf(client);
  fn(SessionView{impl_->points_, impl_->grid_, *selection});
}

void Session::ReadAt(
    std::string_view client,
    const std::function<void(const SessionView&, std::uint64_t version)>& fn) const {
  std::shared_lock lock(impl_->mu_);
  const std::shared_ptr<const Selection> selection = impl_->SelectionOf(client);
  fn(SessionView{impl_->points_, impl_->grid_, *selection}, impl_->version_);
}

OutlierCache& Session::outlier_cache() const { return impl_->outlier_cache_; }

std::pair<PointSet, std::uint64_t> Session::Snapshot(SnapshotOrder order) const {
  const std::shared_ptr<const CommittedState> state = impl_->Committed();
  // Ascending ids, not the session's spatial slot order: exports keep the file order.
  PointSet points = order == SnapshotOrder::kIds ? state->points->ToPointSetInIdOrder()
                                                 : state->points->ToPointSet();
  return {std::move(points), state->summary.version};
}

absl::StatusOr<std::size_t> Session::SelectBrush(std::string_view client, const Brush& brush,
                                                 SelectOp op) {
  if (auto s = Validate(brush); !s.ok()) return s;
  std::shared_lock lock(impl_->mu_);
  if (auto s = impl_->CheckOpen(); !s.ok()) return s;
  const BrushVolume volume(brush, impl_->points_.origin());
  const std::vector<Slot> slots = SlotsInBrush(impl_->points_, impl_->grid_, volume);
  std::vector<PointId> ids;
  ids.reserve(slots.size());
  for (Slot slot : slots) ids.push_back(impl_->points_.id(slot));
  std::lock_guard sel_lock(impl_->selections_mu_);
  auto it = impl_->selections_.find(client);
  Selection next = it == impl_->selections_.end() ? Selection() : *it->second;
  next.Prune(impl_->points_);
  if (op == SelectOp::kAdd) {
    next.Add(ids);
  } else {
    next.Subtract(ids);
  }
  const std::size_t size = next.size();
  if (auto s = impl_->StoreSelection(client, std::move(next)); !s.ok()) return s;
  return size;
}

std::size_t Session::ClearSelection(std::string_view client) {
  std::shared_lock lock(impl_->mu_);
  if (!impl_->CheckOpen().ok()) return 0;
  std::lock_guard sel_lock(impl_->selections_mu_);
  impl_->StoreSelection(client, Selection()).IgnoreError();  // logged inside
  return 0;
}

std::size_t Session::InvertSelection(std::string_view client) {
  std::shared_lock lock(impl_->mu_);
  std::lock_guard sel_lock(impl_->selections_mu_);
  auto it = impl_->selections_.find(client);
  Selection next = it == impl_->selections_.end() ? Selection() : *it->second;
  if (!impl_->CheckOpen().ok()) return next.size();
  next.Invert(impl_->points_);
  const std::size_t size = next.size();
  impl_->StoreSelection(client, std::move(next)).IgnoreError();  // logged inside
  return size;
}

Selection Session::GetSelection(std::string_view client) const {
  std::shared_lock lock(impl_->mu_);
  Selection selection = *impl_->SelectionOf(client);
  selection.Prune(impl_->points_);
  return selection;
}

bool Session::DeltasSince(std::uint64_t from_version,
                          std::vector<std::shared_ptr<const Delta>>* out) const {
  std::lock_guard lock(impl_->log_mu_);
  out->clear();
  const auto& log = impl_->log_;
  const std::uint64_t current =
      log.empty() ? impl_->Committed()->summary.version : log.back().delta->version;
  if (from_version >= current) return true;
  if (log.empty() || log.front().delta->version > from_version + 1) return false;
  const std::size_t first = static_cast<std::size_t>(from_version + 1 - log.front().delta->version);
  out->reserve(log.size() - first);
  for (std::size_t i = first; i < log.size(); ++i) out->push_back(log[i].delta);
  return true;
}

SubscriberId Session::Subscribe(DeltaListener listener) {
  std::lock_guard lock(impl_->subscribers_mu_);
  const SubscriberId id = impl_->next_subscriber_++;
  impl_->subscribers_.emplace(id, std::make_shared<DeltaListener>(std::move(listener)));
  return id;
}

void Session::Unsubscribe(SubscriberId id) {
  std::lock_guard lock(impl_->subscribers_mu_);
  impl_->subscribers_.erase(id);
}

std::size_t Session::MemoryBytes() const {
  std::shared_lock lock(impl_->mu_);
  std::lock_guard log_lock(impl_->log_mu_);
  std::size_t bytes = impl_->points_.MemoryBytes() + impl_->grid_.MemoryBytes() +
                      impl_->outlier_cache_.MemoryBytes() +
                      impl_->Committed()->points->MemoryBytes();
  std::unordered_set<const Delta*> counted;
  for (const auto* entries : {&impl_->undo_, &impl_->redo_, &impl_->log_}) {
    for (const Entry& e : *entries) {
      if (counted.insert(e.delta.get()).second) bytes += e.bytes;
    }
  }
  std::lock_guard sel_lock(impl_->selections_mu_);
  for (const auto& [client, selection] : impl_->selections_) {
    bytes += selection->size() * sizeof(PointId);
  }
  return bytes;
}

void Session::AttachStore(std::shared_ptr<SessionStore> store, StoreMaintenance* maintenance) {
  std::lock_guard writer(impl_->writer_mu_);
  std::unique_lock lock(impl_->mu_);
  impl_->store_ = std::move(store);
  impl_->maintenance_ = maintenance;
}

std::shared_ptr<SessionStore> Session::store() const {
  std::shared_lock lock(impl_->mu_);
  return impl_->store_;
}

void Session::Close() {
  std::unique_lock lock(impl_->mu_);
  impl_->closed_ = true;
  impl_->store_ = nullptr;
}

bool Session::closed() const {
  std::shared_lock lock(impl_->mu_);
  return impl_->closed_;
}

}  // namespace scanclean
