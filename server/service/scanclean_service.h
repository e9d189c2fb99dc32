// The gRPC service scanclean.v1.ScanClean over a SessionManager (DESIGN.md §5-7).
#ifndef SCANCLEAN_SERVER_SERVICE_SCANCLEAN_SERVICE_H_
#define SCANCLEAN_SERVER_SERVICE_SCANCLEAN_SERVICE_H_

#include <memory>
#include <string>

#include "scanclean/v1/scanclean.grpc.pb.h"
#include "server/service/service_options.h"
#include "server/session/session_manager.h"

namespace scanclean::service {

class ServiceCore;

// Implements every RPC with the callback API: each method hands the call to its function or
// reactor (calls.h) over the shared ServiceCore. Tool work runs on a per-session strand over a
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
  // The metrics endpoint's text (RenderMetrics, server/service/metrics.h).
  std::string MetricsText() const;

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
  grpc::ServerUnaryReactor* UpdatePresence(grpc::CallbackServerContext* context,
                                           const v1::PresenceRequest* request,
                                           v1::PresenceResponse* response) override;
  grpc::ServerWriteReactor<v1::ClassifyOutliersChunk>* ClassifyOutliers(
      grpc::CallbackServerContext* context, const v1::ClassifyOutliersRequest* request) override;
  grpc::ServerWriteReactor<v1::BackupChunk>* Backup(grpc::CallbackServerContext* context,
                                                    const v1::BackupRequest* request) override;

 private:
  std::unique_ptr<ServiceCore> core_;
};

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_SCANCLEAN_SERVICE_H_
