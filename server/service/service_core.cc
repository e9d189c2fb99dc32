#include "server/service/service_core.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <thread>

#include "absl/strings/str_cat.h"
#include "server/core/log_text.h"
#include "server/core/status_util.h"

namespace scanclean::service {
namespace {

int DefaultThreads(int requested) {
  if (requested > 0) return requested;
  const unsigned hw = std::thread::hardware_concurrency();
  return static_cast<int>(std::max(2u, hw));
}

}  // namespace

void ServiceCounters::AddQueuedBytes(std::size_t bytes) {
  const std::size_t now = watch_queued_bytes.fetch_add(bytes) + bytes;
  std::size_t peak = watch_queued_peak_bytes.load();
  while (now > peak && !watch_queued_peak_bytes.compare_exchange_weak(peak, now)) {
  }
}

void ServiceCounters::SubQueuedBytes(std::size_t bytes) { watch_queued_bytes.fetch_sub(bytes); }

ServiceCore::ServiceCore(SessionManager* manager, const ServiceOptions& options)
    : manager_(manager),
      options_(options),
      edit_pool_("edit", DefaultThreads(options.edit_threads), options.max_threads),
      io_pool_("io", std::max(1, options.io_threads)),
      strands_(&edit_pool_, options.session_readers),
      presence_(std::chrono::duration_cast<PresenceBoard::Clock::duration>(
                    std::chrono::duration<double, std::milli>(
                        std::max(0.0, options.presence_min_interval_ms))),
                std::chrono::duration_cast<PresenceBoard::Clock::duration>(
                    std::chrono::duration<double, std::milli>(
                        std::max(0.0, options.presence_timeout_ms)))),
      requests_(options.request_window_per_client, options.request_window_clients) {}

absl::Status ServiceCore::CheckAccepting() const {
  if (shutting_down()) return absl::UnavailableError("the server is shutting down");
  return absl::OkStatus();
}

void ServiceCore::Stop() {
  edit_pool_.Stop();
  io_pool_.Stop();
}

absl::StatusOr<Caller> ServiceCore::Authorize(const grpc::ServerContextBase& context,
                                              Role needed) const {
  if (options_.authenticator == nullptr) {
    Caller caller;
    caller.peer = context.peer();
    return caller;
  }
  absl::StatusOr<Caller> caller = options_.authenticator->Authenticate(context);
  if (!caller.ok()) {
    spdlog::debug("refused {}: unauthenticated", LogSafe(context.peer()));
    return caller.status();
  }
  if (absl::Status s = caller->Require(needed); !s.ok()) {
    spdlog::debug("refused {} ({}): needs the {} role", LogSafe(caller->LogName()),
                  LogSafe(context.peer()), RoleName(needed));
    return s;
  }
  return caller;
}

absl::StatusOr<std::shared_ptr<Session>> ServiceCore::FindSession(const Caller& caller,
                                                                  std::string_view id_or_name,
                                                                  std::string_view field) const {
  if (id_or_name.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(AbslView(field), ": required"));
  }
  if (caller.SeesEverySession()) return manager_->Get(id_or_name);
  absl::StatusOr<SessionRef> ref = manager_->Resolve(id_or_name);
  if (!ref.ok()) return ref.status();
  if (!caller.CanSee(ref->name)) return SessionNotVisible(id_or_name);
  return manager_->Get(ref->id);
}

absl::Status ServiceCore::SessionDeleted(std::string_view id, std::string_view name) {
  return absl::NotFoundError(
      absl::StrCat("session ", AbslView(id), " ('", LogSafe(name), "') was deleted"));
}

void ServiceCore::OnSessionDeleted(std::string_view id, std::string_view name) {
  FinishWatchersOf(watchers_, id, SessionDeleted(id, name));
  strands_.Forget(id);
  presence_.Forget(id);
  requests_.Forget(id);
}

ServiceStats ServiceCore::Stats() const {
  ServiceStats s;
  s.watchers = watchers_.Count();
  s.watch_queued_bytes = counters_.watch_queued_bytes.load();
  s.watch_queued_peak_bytes = counters_.watch_queued_peak_bytes.load();
  s.resyncs = counters_.resyncs.load();
  s.edits = counters_.edits.load();
  s.progress_events = counters_.progress_events.load();
  s.presence_updates = counters_.presence_updates.load();
  s.outlier_classifications = counters_.outlier_classifications.load();
  s.outlier_scores_reused = counters_.outlier_scores_reused.load();
  return s;
}

}  // namespace scanclean::service
