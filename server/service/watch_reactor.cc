// The Watch stream: a snapshot in chunks, then every delta in version order, with a bounded
// queue per watcher; a watcher that falls behind gets a ResyncEvent and a fresh snapshot.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "proto/wire/wire_codec.h"
#include "server/core/log_text.h"
#include "server/service/calls.h"
#include "server/service/status_map.h"

namespace scanclean::service {

// Deltas up to this size are packed on the gRPC thread that completed the previous write.
constexpr std::size_t kPackInlineBytes = 256u << 10;

class WatchReactor;

// State of one watcher, shared by the reactor, the session subscription and io tasks.
class WatchState : public WatchTarget, public std::enable_shared_from_this<WatchState> {
 public:
  // `snapshot_order`: the order of the points in this watcher's snapshots (WatchRequest.id_order).
  WatchState(ServiceCore* core, std::shared_ptr<Session> session, std::string client,
             Session::SnapshotOrder snapshot_order)
      : core_(core),
        session_(std::move(session)),
        client_(std::move(client)),
        snapshot_order_(snapshot_order) {}

  ~WatchState() override { core_->counters().SubQueuedBytes(pending_bytes_); }

  // Called once the reactor exists.
  void Start(WatchReactor* reactor, std::uint64_t from_version);
  // From the reactor callbacks.
  void OnWriteDone(bool ok);
  void OnCancel();
  void OnDone();
  // WatchTarget: ends the stream after the write in flight (shutdown); progress of the tool
  // running on the session replaces any unsent progress event.
  void RequestFinish(const absl::Status& status) override;
  void OnProgress(const v1::ProgressEvent& event) override;
  // The latest presence list replaces an unsent one; it waits for the live phase.
  void OnPresence(const v1::PresenceEvent& event) override;
  // The list at the stream's start, unless an update came meanwhile.
  void OfferPresence(const v1::PresenceEvent& event);
  // Counts this watcher on its session until the stream is done.
  void SetStreamPresence(PresenceTable::Entry entry) { stream_presence_ = std::move(entry); }

 private:
  enum class Phase {
    kStarting,      // subscribed, nothing decided yet
    kNeedSnapshot,  // the next message starts a snapshot
    kSnapshot,      // streaming snapshot chunks
    kLive,          // sending deltas
  };

  // Subscriber callback: runs on the applying thread under the session's writer lock; only
  // queues and schedules.
  void OnDelta(const std::shared_ptr<const Delta>& delta);
  void SchedulePumpLocked();
  // Sends the next message if the stream is free (runs on the io pool).
  void Pump();
  void ClearPendingLocked();
  void DropPendingUpToLocked(std::uint64_t version);
  void ResyncLocked(std::string reason);
  // Builds the next snapshot message (begin, points, end).
  void NextSnapshotMessageLocked(v1::WatchEvent* event);
  // Builds the next message of a live stream into event_ (a resync, the next delta, or the
  // latest progress); false when there is nothing to send. May unlock `lock` while packing.
  bool NextLiveEventLocked(std::unique_lock<std::mutex>& lock);

  ServiceCore* const core_;
  const std::shared_ptr<Session> session_;
  const std::string client_;  // for log lines, escaped
  const Session::SnapshotOrder snapshot_order_;
  PresenceTable::Entry stream_presence_;  // set before Start, reset in OnDone

  std::mutex mu_;
  WatchReactor* reactor_ = nullptr;  // null once done
  SubscriberId subscription_ = 0;
  bool subscribed_ = false;
  Phase phase_ = Phase::kStarting;
  bool write_in_flight_ = false;  // also set while a message is being prepared
  bool pump_scheduled_ = false;
  bool finished_ = false;
  bool finish_requested_ = false;
  grpc::Status finish_status_;

  std::map<std::uint64_t, std::shared_ptr<const Delta>> pending_;
  std::size_t pending_bytes_ = 0;
  // When each delta of pending_ that came live from the session (not from its log at the
  // start) was committed, and the commit time of the delta being written: the watch delivery
  // latency of the metrics (LatencyWindow).
  std::map<std::uint64_t, std::chrono::steady_clock::time_point> committed_at_;
  std::optional<std::chrono::steady_clock::time_point> writing_committed_at_;
  std::uint64_t sent_version_ = 0;  // the version the client holds after what was sent
  bool resync_due_ = false;
  std::string resync_reason_;
  // The latest unsent progress event. Sent only when no delta is waiting, and dropped when a
  // delta arrives (the tool that reported it has committed), so progress never delays or
  // reorders deltas.
  std::optional<v1::ProgressEvent> progress_;
  // The latest unsent presence list: after the deltas waiting, never dropped.
  std::optional<v1::PresenceEvent> presence_;

  std::shared_ptr<const PointSnapshot> snapshot_;  // the committed points being streamed
  std::uint64_t snapshot_version_ = 0;
  Slot snapshot_cursor_ = 0;
  bool snapshot_begun_ = false;

  v1::WatchEvent event_;  // the message being written
};

class WatchReactor : public grpc::ServerWriteReactor<v1::WatchEvent> {
 public:
  explicit WatchReactor(std::shared_ptr<WatchState> state) : state_(std::move(state)) {}
  void OnWriteDone(bool ok) override { state_->OnWriteDone(ok); }
  void OnCancel() override { state_->OnCancel(); }
  void OnDone() override {
    state_->OnDone();
    delete this;
  }

 private:
  std::shared_ptr<WatchState> state_;
};

void WatchState::Start(WatchReactor* reactor, std::uint64_t from_version) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    reactor_ = reactor;
  }
  // Subscribe first, then look at the session: every delta after the snapshot (or after
  // from_version) is then either in the log or delivered to OnDelta.
  std::weak_ptr<WatchState> weak = weak_from_this();
  const SubscriberId id = session_->Subscribe([weak](const std::shared_ptr<const Delta>& delta) {
    if (auto self = weak.lock()) self->OnDelta(delta);
  });
  bool ahead = false;
  std::uint64_t current = 0;
  std::vector<std::shared_ptr<const Delta>> since;
  bool have_log = false;
  if (from_version > 0) {
    current = session_->version();
    ahead = from_version > current;
    if (!ahead) have_log = session_->DeltasSince(from_version, &since);
  }
  bool unsubscribe = false;
  {
    std::lock_guard<std::mutex> lock(mu_);
    subscription_ = id;
    subscribed_ = true;
    if (finished_ || reactor_ == nullptr) {
      unsubscribe = true;
    } else if (ahead) {
      finish_requested_ = true;
      finish_status_ = ToGrpcStatus(absl::InvalidArgumentError(absl::StrCat(
          "from_version: ", from_version, " is ahead of the session's version ", current)));
    } else if (from_version == 0) {
      phase_ = Phase::kNeedSnapshot;
      resync_due_ = false;
    } else if (!have_log) {
      sent_version_ = from_version;
      phase_ = Phase::kLive;
      ResyncLocked(absl::StrCat("the delta log no longer reaches back to version ", from_version));
    } else {
      sent_version_ = from_version;
      phase_ = Phase::kLive;
      // Merge with what the subscription delivered meanwhile (keyed by version).
      for (auto& delta : since) {
        if (delta->version <= sent_version_ || pending_.contains(delta->version)) continue;
        const std::size_t bytes = wire::DeltaBytes(*delta);
        pending_.emplace(delta->version, std::move(delta));
        pending_bytes_ += bytes;
        core_->counters().AddQueuedBytes(bytes);
      }
      DropPendingUpToLocked(sent_version_);
    }
    SchedulePumpLocked();
  }
  if (unsubscribe) session_->Unsubscribe(id);
  spdlog::debug("session {} tool watch client {}: from version {}", session_->id(), client_,
                from_version);
}

void WatchState::OnDelta(const std::shared_ptr<const Delta>& delta) {
  std::lock_guard<std::mutex> lock(mu_);
  if (finished_ || reactor_ == nullptr) return;
  const std::uint64_t floor = phase_ == Phase::kSnapshot ? snapshot_version_
                              : phase_ == Phase::kLive   ? sent_version_
                                                         : 0;
  progress_.reset();
  if (delta->version <= floor) return;
  if (pending_.contains(delta->version)) return;
  const std::size_t bytes = wire::DeltaBytes(*delta);
  pending_.emplace(delta->version, delta);
  committed_at_.emplace(delta->version, std::chrono::steady_clock::now());
  pending_bytes_ += bytes;
  core_->counters().AddQueuedBytes(bytes);
  if (pending_.size() > core_->options().watch_queue_max_deltas ||
      pending_bytes_ > core_->options().watch_queue_max_bytes) {
    if (phase_ == Phase::kNeedSnapshot) {
      // The snapshot about to be taken holds these deltas anyway.
      ClearPendingLocked();
    } else {
      ResyncLocked(absl::StrCat("the watcher fell behind: ", pending_.size(), " deltas (",
                                pending_bytes_, " bytes) unsent"));
    }
  }
  SchedulePumpLocked();
}

void WatchState::OnProgress(const v1::ProgressEvent& event) {
  std::lock_guard<std::mutex> lock(mu_);
  if (finished_ || finish_requested_ || reactor_ == nullptr) return;
  progress_ = event;
  SchedulePumpLocked();
}

void WatchState::OnPresence(const v1::PresenceEvent& event) {
  std::lock_guard<std::mutex> lock(mu_);
  if (finished_ || finish_requested_ || reactor_ == nullptr) return;
  presence_ = event;
  SchedulePumpLocked();
}

void WatchState::OfferPresence(const v1::PresenceEvent& event) {
  std::lock_guard<std::mutex> lock(mu_);
  if (!presence_.has_value()) presence_ = event;
}

void WatchState::DropPendingUpToLocked(std::uint64_t version) {
  for (auto it = pending_.begin(); it != pending_.end() && it->first <= version;) {
    const std::size_t bytes = wire::DeltaBytes(*it->second);
    pending_bytes_ -= bytes;
    core_->counters().SubQueuedBytes(bytes);
    it = pending_.erase(it);
  }
  committed_at_.erase(committed_at_.begin(), committed_at_.upper_bound(version));
}

void WatchState::ClearPendingLocked() {
  core_->counters().SubQueuedBytes(pending_bytes_);
  pending_.clear();
  pending_bytes_ = 0;
  committed_at_.clear();
}

void WatchState::ResyncLocked(std::string reason) {
  ClearPendingLocked();
  if (!resync_due_) {
    resync_due_ = true;
    resync_reason_ = std::move(reason);
  }
}

void WatchState::SchedulePumpLocked() {
  if (pump_scheduled_ || write_in_flight_ || finished_) return;
  pump_scheduled_ = true;
  core_->io_pool().Post([self = shared_from_this()] { self->Pump(); });
}

void WatchState::NextSnapshotMessageLocked(v1::WatchEvent* event) {
  event->Clear();
  if (!snapshot_begun_) {
    snapshot_begun_ = true;
    v1::SnapshotBegin* begin = event->mutable_snapshot_begin();
    begin->set_version(snapshot_version_);
    wire::FillSchema(*snapshot_, begin->mutable_schema());
    begin->set_point_count(snapshot_->size());
    return;
  }
  if (snapshot_cursor_ < snapshot_->slot_count()) {
    // Enough slots for one chunk of live points (tombstones are skipped).
    const std::size_t want = std::max<std::size_t>(1, core_->options().snapshot_chunk_points);
    Slot end = snapshot_cursor_;
    std::size_t live = 0;
    while (end < snapshot_->slot_count() && live < want) {
      if (snapshot_->is_live(end)) ++live;
      ++end;
    }
    wire::PackSnapshotRange(*snapshot_, snapshot_cursor_, end, event->mutable_snapshot_points());
    snapshot_cursor_ = end;
    return;
  }
  event->mutable_snapshot_end()->set_version(snapshot_version_);
  snapshot_.reset();
  sent_version_ = snapshot_version_;
  phase_ = Phase::kLive;
}

bool WatchState::NextLiveEventLocked(std::unique_lock<std::mutex>& lock) {
  DropPendingUpToLocked(sent_version_);  // late notifications the client already holds
  if (!resync_due_ && !pending_.empty() && pending_.begin()->first != sent_version_ + 1) {
    // Cannot happen with subscribe-then-read; recover rather than send a gap.
    ResyncLocked(absl::StrCat("missing delta ", sent_version_ + 1));
  }
  if (resync_due_) {
    resync_due_ = false;
    event_.Clear();
    event_.mutable_resync()->set_version(sent_version_);
    event_.mutable_resync()->set_reason(resync_reason_);
    core_->counters().resyncs.fetch_add(1);
    spdlog::info("session {} tool watch client {}: resync at version {}: {}", session_->id(),
                 client_, sent_version_, resync_reason_);
    phase_ = Phase::kNeedSnapshot;
    return true;
  }
  if (!pending_.empty()) {
    auto it = pending_.begin();
    std::shared_ptr<const Delta> delta = std::move(it->second);
    const std::size_t bytes = wire::DeltaBytes(*delta);
    pending_bytes_ -= bytes;
    core_->counters().SubQueuedBytes(bytes);
    pending_.erase(it);
    sent_version_ = delta->version;
    if (auto at = committed_at_.find(sent_version_); at != committed_at_.end()) {
      writing_committed_at_ = at->second;
      committed_at_.erase(at);
    }
    lock.unlock();  // we hold the stream (write_in_flight_), so packing can run unlocked
    event_.Clear();
    wire::PackDelta(*delta, event_.mutable_delta());
    lock.lock();
    return true;
  }
  if (presence_.has_value()) {
    event_.Clear();
    *event_.mutable_presence() = std::move(*presence_);
    presence_.reset();
    return true;
  }
  if (progress_.has_value()) {
    event_.Clear();
    *event_.mutable_progress() = std::move(*progress_);
    progress_.reset();
    return true;
  }
  return false;
}

void WatchState::Pump() {
  WatchReactor* reactor = nullptr;
  bool finish_now = false;
  {
    std::lock_guard<std::mutex> lock(mu_);
    pump_scheduled_ = false;
    if (finished_ || reactor_ == nullptr || write_in_flight_) return;
    reactor = reactor_;
    if (finish_requested_) {
      finished_ = true;
      ClearPendingLocked();
      finish_now = true;
    } else {
      write_in_flight_ = true;  // claim the stream while preparing
    }
  }
  if (finish_now) {
    reactor->Finish(finish_status_);
    return;
  }
  bool need_snapshot = false;
  {
    std::lock_guard<std::mutex> lock(mu_);
    need_snapshot = phase_ == Phase::kNeedSnapshot;
  }
  // The last committed version: shared, not copied, in slot order (taken outside our lock,
  // which the session's subscriber callback takes).
  std::shared_ptr<const PointSnapshot> snap;
  std::uint64_t snap_version = 0;
  if (need_snapshot) {
    const std::shared_ptr<const CommittedState> committed = session_->Committed();
    snap_version = committed->summary.version;
    snap = snapshot_order_ == Session::SnapshotOrder::kSlots
               ? committed->points
               : PointSnapshot::Of(committed->points->ToPointSetInIdOrder());
  }

  std::unique_lock<std::mutex> lock(mu_);
  if (finished_ || reactor_ == nullptr) {
    write_in_flight_ = false;
    return;
  }
  bool event_ready = true;
  if (need_snapshot) {
    snapshot_ = std::move(snap);
    snapshot_version_ = snap_version;
    snapshot_cursor_ = 0;
    snapshot_begun_ = false;
    phase_ = Phase::kSnapshot;
    resync_due_ = false;                       // the fresh snapshot is the resync
    DropPendingUpToLocked(snapshot_version_);  // the snapshot already holds them
    NextSnapshotMessageLocked(&event_);
  } else if (phase_ == Phase::kSnapshot) {
    NextSnapshotMessageLocked(&event_);
  } else if (phase_ == Phase::kLive) {
    event_ready = NextLiveEventLocked(lock);
  } else {
    event_ready = false;
  }
  if (!event_ready) {
    write_in_flight_ = false;
    if (finish_requested_ && !finished_) {
      finished_ = true;
      ClearPendingLocked();
      reactor = reactor_;
      const grpc::Status status = finish_status_;
      lock.unlock();
      reactor->Finish(status);
    }
    return;
  }
  reactor = reactor_;
  lock.unlock();
  // No buffer hint even when more deltas wait: a hinted write may be held back until a later
  // write flushes it, and the next write only starts once this one is done.
  grpc::WriteOptions write_options;
  reactor->StartWrite(&event_, write_options);
}

void WatchState::OnWriteDone(bool ok) {
  WatchReactor* reactor = nullptr;
  grpc::Status status;
  bool pump_here = false;
  {
    std::lock_guard<std::mutex> lock(mu_);
    write_in_flight_ = false;
    if (ok && writing_committed_at_.has_value()) {
      core_->counters().watch_delivery_seconds.Add(
          std::chrono::duration<double>(std::chrono::steady_clock::now() - *writing_committed_at_)
              .count());
    }
    writing_committed_at_.reset();
    if (finished_) return;
    if (!ok || finish_requested_) {
      finished_ = true;
      reactor = reactor_;
      status = ok ? finish_status_ : ToGrpcStatus(absl::CancelledError("the watcher went away"));
      ClearPendingLocked();
    } else if (!pump_scheduled_ && phase_ == Phase::kLive && !resync_due_ &&
               (pending_.empty() ||
                wire::DeltaBytes(*pending_.begin()->second) <= kPackInlineBytes)) {
      // The next message is a small delta (or a progress event, or nothing): pack it on this
      // thread rather than paying a hop to the io pool per message. Snapshots, resyncs and
      // large deltas still go through the pool.
      pump_scheduled_ = true;  // claims the pump; Pump() clears it
      pump_here = true;
    } else {
      SchedulePumpLocked();
    }
  }
  if (reactor != nullptr) reactor->Finish(status);
  if (pump_here) Pump();
}

void WatchState::RequestFinish(const absl::Status& finish_status) {
  const grpc::Status status = ToGrpcStatus(finish_status);
  WatchReactor* reactor = nullptr;
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (finished_ || finish_requested_) return;
    finish_requested_ = true;
    finish_status_ = status;
    if (!write_in_flight_ && !pump_scheduled_ && reactor_ != nullptr) {
      finished_ = true;
      reactor = reactor_;
      ClearPendingLocked();
    }
  }
  if (reactor != nullptr) reactor->Finish(status);
}

void WatchState::OnCancel() { RequestFinish(absl::CancelledError("the watch was cancelled")); }

void WatchState::OnDone() {
  SubscriberId id = 0;
  bool unsubscribe = false;
  {
    std::lock_guard<std::mutex> lock(mu_);
    reactor_ = nullptr;
    finished_ = true;
    ClearPendingLocked();
    snapshot_.reset();
    unsubscribe = subscribed_;
    subscribed_ = false;
    id = subscription_;
    stream_presence_.Reset();
  }
  if (unsubscribe) session_->Unsubscribe(id);
  spdlog::debug("session {} tool watch client {}: done", session_->id(), client_);
}

grpc::ServerWriteReactor<v1::WatchEvent>* NewWatchReactor(ServiceCore* core,
                                                          grpc::CallbackServerContext* context,
                                                          const v1::WatchRequest* request) {
  auto fail = [](const absl::Status& status) {
    // A reactor that only finishes.
    class Failed : public grpc::ServerWriteReactor<v1::WatchEvent> {
     public:
      explicit Failed(const absl::Status& s) { Finish(ToGrpcStatus(s)); }
      void OnDone() override { delete this; }
    };
    return new Failed(status);
  };
  if (absl::Status s = core->CheckAccepting(); !s.ok()) return fail(s);
  absl::StatusOr<Caller> caller = core->Authorize(*context, Role::kViewer);
  if (!caller.ok()) return fail(caller.status());
  absl::StatusOr<std::string> client = caller->ClientFor(request->client());
  if (!client.ok()) return fail(client.status());
  absl::StatusOr<std::shared_ptr<Session>> session =
      core->FindSession(*caller, request->session(), "session");
  if (!session.ok()) return fail(session.status());
  auto state = std::make_shared<WatchState>(
      core, *session, LogSafe(*client),
      request->id_order() ? Session::SnapshotOrder::kIds : Session::SnapshotOrder::kSlots);
  const std::size_t limit = core->options().max_watchers_per_session;
  if (!core->watchers().Add((*session)->id(), state, limit)) {
    spdlog::info("session {} watch client {}: refused, {} watchers open", (*session)->id(),
                 LogSafe(*client), limit);
    return fail(absl::ResourceExhaustedError(
        absl::StrCat("session '", (*session)->id(), "' has ", limit,
                     " open watch streams, the most one session may have "
                     "(--max-watchers-per-session)")));
  }
  state->SetStreamPresence(
      core->streams().Enter((*session)->id(), *client, PresenceTable::Kind::kWatch));
  auto* reactor = new WatchReactor(state);
  // Who is there already (a later update, published to the registered stream, replaces it).
  v1::PresenceEvent present = core->presence().List((*session)->id(), PresenceBoard::Clock::now());
  if (present.clients_size() > 0) state->OfferPresence(present);
  state->Start(reactor, request->from_version());
  // Deleted between the lookup and the registration: DeleteSession did not see this stream.
  if ((*session)->closed()) {
    state->RequestFinish(ServiceCore::SessionDeleted((*session)->id(), (*session)->name()));
  }
  return reactor;
}

}  // namespace scanclean::service
