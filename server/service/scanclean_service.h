// The gRPC service scanclean.v1.ScanClean over a SessionManager (DESIGN.md §5-7).
#ifndef SCANCLEAN_SERVER_SERVICE_SCANCLEAN_SERVICE_H_
#define SCANCLEAN_SERVER_SERVICE_SCANCLEAN_SERVICE_H_

#include <cstddef>
#include <cstdint>
#include <memory>

#include "scanclean/v1/scanclean.grpc.pb.h"
#include "server/core/io/point_file.h"
#include "server/session/session_manager.h"

namespace scanclean::service {

struct ServiceOptions {
  std::uint64_t max_upload_bytes = 4ull << 30;    // bytes of one uploaded file
  ReadLimits read_limits;                         // applied when parsing uploads
  std::size_t watch_queue_max_bytes = 64u << 20;  // unsent delta bytes per watcher
  std::size_t watch_queue_max_deltas = 512;       // unsent deltas per watcher
  std::size_t snapshot_chunk_points = 65536;      // points per snapshot PointChunk
  std::size_t download_chunk_bytes = 1u << 20;    // bytes per DownloadChunk
  int edit_max_in_flight = 16;                    // requests per Edit stream not yet answered
  int edit_threads = 0;                           // tool workers; 0 = hardware threads
  int io_threads = 2;                             // snapshot / delta packing workers
  double progress_min_interval_ms = 50.0;         // ProgressEvents per stage at most this often
  double progress_min_step = 0.05;                // ... unless the fraction grew this much
};

// Counters for tests and monitoring.
struct ServiceStats {
  std::size_t watchers = 0;                 // open Watch streams
  std::size_t watch_queued_bytes = 0;       // unsent delta bytes over all watchers, now
  std::size_t watch_queued_peak_bytes = 0;  // the largest value watch_queued_bytes reached
  std::uint64_t resyncs = 0;                // ResyncEvents sent
  std::uint64_t edits = 0;                  // committed tool edits, undos and redos
  std::uint64_t progress_events = 0;        // ProgressEvents published (before coalescing)
  // ClassifyOutliers calls and `outliers` tool runs that classified (a neighbour search) and
  // that reused a session's cached scores instead.
  std::uint64_t outlier_classifications = 0;
  std::uint64_t outlier_scores_reused = 0;
};

struct ServiceCore;

// Implements every RPC with the callback API. Tool work runs on a per-session strand over a
// worker pool, never on gRPC's threads; watchers are fed by session subscriptions through a
// bounded per-stream queue. Thread-safe.
class ScanCleanService final : public scanclean::v1::ScanClean::CallbackService {
 public:
  ScanCleanService(SessionManager* manager, const ServiceOptions& options);
  ~ScanCleanService() override;

  // New calls fail with UNAVAILABLE; open Watch streams are finished with UNAVAILABLE.
  // Call before grpc::Server::Shutdown.
  void BeginShutdown();
  // Waits for queued work and joins the workers (after grpc::Server::Shutdown).
  void Stop();

  ServiceStats stats() const;

  grpc::ServerUnaryReactor* CreateSession(grpc::CallbackServerContext* context,
                                          const v1::CreateSessionRequest* request,
                                          v1::SessionInfo* response) override;
  grpc::ServerUnaryReactor* ListSessions(grpc::CallbackServerContext* context,
                                         const v1::ListSessionsRequest* request,
                                         v1::ListSessionsResponse* response) override;
  grpc::ServerUnaryReactor* GetSession(grpc::CallbackServerContext* context,
                                       const v1::GetSessionRequest* request,
                                       v1::SessionInfo* response) override;
  grpc::ServerUnaryReactor* DeleteSession(grpc::CallbackServerContext* context,
                                          const v1::DeleteSessionRequest* request,
                                          v1::DeleteSessionResponse* response) override;
  grpc::ServerReadReactor<v1::UploadRequest>* Upload(grpc::CallbackServerContext* context,
                                                     v1::UploadResponse* response) override;
  grpc::ServerWriteReactor<v1::DownloadChunk>* Download(
      grpc::CallbackServerContext* context, const v1::DownloadRequest* request) override;
  grpc::ServerBidiReactor<v1::ToolRequest, v1::ToolResponse>* Edit(
      grpc::CallbackServerContext* context) override;
  grpc::ServerUnaryReactor* Apply(grpc::CallbackServerContext* context,
                                  const v1::ToolRequest* request,
                                  v1::ToolResponse* response) override;
  grpc::ServerUnaryReactor* ListTools(grpc::CallbackServerContext* context,
                                      const v1::ListToolsRequest* request,
                                      v1::ListToolsResponse* response) override;
  grpc::ServerUnaryReactor* Undo(grpc::CallbackServerContext* context,
                                 const v1::UndoRequest* request,
                                 v1::ToolResponse* response) override;
  grpc::ServerUnaryReactor* Redo(grpc::CallbackServerContext* context,
                                 const v1::UndoRequest* request,
                                 v1::ToolResponse* response) override;
  grpc::ServerUnaryReactor* Select(grpc::CallbackServerContext* context,
                                   const v1::SelectRequest* request,
                                   v1::SelectResponse* response) override;
  grpc::ServerWriteReactor<v1::WatchEvent>* Watch(grpc::CallbackServerContext* context,
                                                  const v1::WatchRequest* request) override;
  grpc::ServerWriteReactor<v1::ClassifyOutliersChunk>* ClassifyOutliers(
      grpc::CallbackServerContext* context, const v1::ClassifyOutliersRequest* request) override;

 private:
  std::unique_ptr<ServiceCore> core_;
};

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_SCANCLEAN_SERVICE_H_
