// ServiceCore: what every call of ScanCleanService shares (internal to server/service).
#ifndef SCANCLEAN_SERVER_SERVICE_SERVICE_CORE_H_
#define SCANCLEAN_SERVER_SERVICE_SERVICE_CORE_H_

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string_view>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/service/auth.h"
#include "server/service/cancel_timer.h"
#include "server/service/latency_window.h"
#include "server/service/presence.h"
#include "server/service/request_window.h"
#include "server/service/service_options.h"
#include "server/service/watcher_registry.h"
#include "server/service/worker_pool.h"
#include "server/session/session_manager.h"

namespace scanclean::service {

// Counters shared by the calls (see ServiceStats for their meaning).
struct ServiceCounters {
  std::atomic<std::size_t> watch_queued_bytes{0};
  std::atomic<std::size_t> watch_queued_peak_bytes{0};
  std::atomic<std::uint64_t> resyncs{0};
  std::atomic<std::uint64_t> edits{0};
  std::atomic<std::uint64_t> progress_events{0};
  std::atomic<std::uint64_t> presence_updates{0};
  std::atomic<std::uint64_t> outlier_classifications{0};
  std::atomic<std::uint64_t> outlier_scores_reused{0};
  // Edits answered OK (tools, undos, redos): their time in the session (tool, apply, store).
  LatencyWindow edit_seconds;
  // Each live delta to each watcher: from its commit until the stream has written it.
  LatencyWindow watch_delivery_seconds;

  void AddQueuedBytes(std::size_t bytes);
  void SubQueuedBytes(std::size_t bytes);
};

// The session manager, the worker pools, the per-session strands, the open watchers, the
// counters and the shutdown flag. The RPC class (ScanCleanService) owns one and hands it to
// every call; calls never reach each other except through it. Thread-safe.
class ServiceCore {
 public:
  // `manager` may be null for tests that only drive progress sinks.
  ServiceCore(SessionManager* manager, const ServiceOptions& options);
  ServiceCore(const ServiceCore&) = delete;
  ServiceCore& operator=(const ServiceCore&) = delete;

  SessionManager* manager() const { return manager_; }
  const ServiceOptions& options() const { return options_; }
  WorkerPool& edit_pool() { return edit_pool_; }  // tools, uploads, downloads, lookups
  WorkerPool& io_pool() { return io_pool_; }      // watch streams: snapshots, delta packing
  StrandMap& strands() { return strands_; }       // per session id: writer strand, readers
  CancelTimer& cancel_timer() { return cancel_timer_; }
  WatcherRegistry& watchers() { return watchers_; }
  PresenceBoard& presence() { return presence_; }
  PresenceTable& streams() { return streams_; }    // clients with open Watch / Edit streams
  RequestWindow& requests() { return requests_; }  // recent answers by request_id (retries)
  ServiceCounters& counters() { return counters_; }

  // Sets the shutdown flag; true the first time.
  bool BeginShutdown() { return !shutting_down_.exchange(true); }
  bool shutting_down() const { return shutting_down_.load(); }
  // UNAVAILABLE while shutting down.
  absl::Status CheckAccepting() const;
  // Joins the pools after running what they hold.
  void Stop();

  // The caller of `context` when its role includes `needed`; UNAUTHENTICATED or
  // PERMISSION_DENIED otherwise (logged at debug level).
  absl::StatusOr<Caller> Authorize(const grpc::ServerContextBase& context, Role needed) const;

  // The session named by `field` (an id or a name) when `caller` may see it: NOT_FOUND (unknown
  // or not the caller's: the same answer), or INVALID_ARGUMENT when empty. The caller's session
  // pattern is checked on the catalog before the session is loaded.
  absl::StatusOr<std::shared_ptr<Session>> FindSession(const Caller& caller,
                                                       std::string_view id_or_name,
                                                       std::string_view field) const;

  ServiceStats Stats() const;

  // What calls on a session that was deleted meanwhile answer: NOT_FOUND naming the deletion.
  static absl::Status SessionDeleted(std::string_view id, std::string_view name);
  // After the session `id` called `name` was deleted: ends its watch streams with SessionDeleted
  // and forgets its strand, presence and recorded answers. Edit streams that used it drop it at
  // their next request (answered with SessionDeleted, or by the session now under that name).
  void OnSessionDeleted(std::string_view id, std::string_view name);

 private:
  SessionManager* const manager_;
  const ServiceOptions options_;
  WorkerPool edit_pool_;
  WorkerPool io_pool_;
  StrandMap strands_;
  WatcherRegistry watchers_;
  PresenceBoard presence_;
  PresenceTable streams_;
  RequestWindow requests_;
  CancelTimer cancel_timer_;
  ServiceCounters counters_;
  std::atomic<bool> shutting_down_{false};
};

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_SERVICE_CORE_H_
