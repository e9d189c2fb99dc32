// State shared by the reactors of ScanCleanService (internal to server/service).
#ifndef SCANCLEAN_SERVER_SERVICE_SERVICE_CORE_H_
#define SCANCLEAN_SERVER_SERVICE_SERVICE_CORE_H_

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <chrono>
#include <cstdint>
#include <list>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>

#include "absl/status/statusor.h"
#include "scanclean/v1/scanclean.pb.h"
#include "server/core/interrupter.h"
#include "server/service/scanclean_service.h"
#include "server/service/status_map.h"
#include "server/service/worker_pool.h"
#include "server/session/session_manager.h"
#include "server/tools/registry.h"

namespace scanclean::service {

class WatchState;

struct ServiceCore {
  ServiceCore(SessionManager* m, const ServiceOptions& o);

  SessionManager* manager;
  ServiceOptions options;
  WorkerPool edit_pool;  // tool work, uploads, downloads, session lookups
  WorkerPool io_pool;    // watch streams: snapshots and delta packing
  StrandMap strands;     // one per session id, over edit_pool

  std::atomic<bool> shutting_down{false};

  std::atomic<std::size_t> watch_queued_bytes{0};
  std::atomic<std::size_t> watch_queued_peak_bytes{0};
  std::atomic<std::uint64_t> resyncs{0};
  std::atomic<std::uint64_t> edits{0};

  std::mutex watchers_mu;
  std::list<std::weak_ptr<WatchState>> watchers;

  std::atomic<std::uint64_t> progress_events{0};          // ProgressEvents handed to watchers
  std::atomic<std::uint64_t> outlier_classifications{0};  // neighbour searches for outliers
  std::atomic<std::uint64_t> outlier_scores_reused{0};    // answered from a session's cache

  void AddQueuedBytes(std::size_t bytes);
  void SubQueuedBytes(std::size_t bytes);

  // UNAVAILABLE while shutting down.
  grpc::Status CheckAccepting() const;

  // The session named by `field`, or NOT_FOUND / INVALID_ARGUMENT (empty).
  absl::StatusOr<std::shared_ptr<Session>> FindSession(std::string_view id_or_name,
                                                       std::string_view field) const;
};

// Fills `info` from a session (takes its read lock).
void FillSessionInfo(const Session& session, v1::SessionInfo* info);
void FillSessionInfo(const SessionSummary& summary, v1::SessionInfo* info);

// The tool request of a wire ToolRequest: tool name and params through the registry, then the
// wire scope (when set) on top. INVALID_ARGUMENT names the field.
absl::StatusOr<ToolRequest> ToToolRequest(const v1::ToolRequest& request);

// The selection owner of a call: the request's client, else the peer address.
std::string ClientName(std::string_view requested, const grpc::CallbackServerContext* context);

void FillToolResponse(const ApplyResult& result, std::uint64_t request_id,
                      v1::ToolResponse* response);
// Counts a committed `outliers` run as a classification or a reuse of cached scores.
void CountOutlierRun(ServiceCore* core, std::string_view tool, bool cached);

// Runs one tool request on the calling thread (a strand), honouring the interrupter and the
// deadline. The `outliers` tool reuses the session's cached scores when they are valid;
// `*cached_scores` (if given) tells whether it did.
absl::StatusOr<ApplyResult> RunToolRequest(Session* session, const ToolRequest& request,
                                           std::string_view client, const Interrupter* interrupter,
                                           std::chrono::system_clock::time_point deadline,
                                           bool* cached_scores = nullptr);

// The ClassifyOutliers stream (deletes itself in OnDone).
grpc::ServerWriteReactor<v1::ClassifyOutliersChunk>* NewClassifyReactor(
    ServiceCore* core, grpc::CallbackServerContext* context,
    const v1::ClassifyOutliersRequest* request);

// Progress of one running tool request, for the session's watchers. Reports (from the tool
// thread or its parallel workers) are clamped to [0, 1], kept non-decreasing per stage and
// thinned to one per `progress_min_interval` unless the fraction advanced by
// `progress_min_step`, a stage changed or the stage completed. A report that races another
// one being published is dropped: the sink never waits for a lock and never for the network.
// Watchers keep only the latest event (coalesced) and drop it when the next delta arrives.
Interrupter::ProgressSink MakeProgressSink(ServiceCore* core, std::string session_id,
                                           std::uint64_t request_id, std::string tool);
// Hands `event` to every live watcher of `session_id` (never blocks on a stream).
void PublishProgress(ServiceCore* core, std::string_view session_id,
                     const v1::ProgressEvent& event);

// Reactors for the streaming calls (each deletes itself in OnDone).
grpc::ServerBidiReactor<v1::ToolRequest, v1::ToolResponse>* NewEditReactor(
    ServiceCore* core, grpc::CallbackServerContext* context);
grpc::ServerWriteReactor<v1::WatchEvent>* NewWatchReactor(ServiceCore* core,
                                                          grpc::CallbackServerContext* context,
                                                          const v1::WatchRequest* request);
// Finishes every open watch stream with `status`.
void FinishAllWatchers(ServiceCore* core, const grpc::Status& status);

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_SERVICE_CORE_H_
