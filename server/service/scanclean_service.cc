#include "server/service/scanclean_service.h"

#include <spdlog/spdlog.h>

#include "server/service/calls.h"
#include "server/service/metrics.h"
#include "server/service/service_core.h"

namespace scanclean::service {

ScanCleanService::ScanCleanService(SessionManager* manager, const ServiceOptions& options)
    : core_(std::make_unique<ServiceCore>(manager, options)) {}

ScanCleanService::~ScanCleanService() { Stop(); }

void ScanCleanService::BeginShutdown() {
  if (!core_->BeginShutdown()) return;
  spdlog::info("service: shutting down");
  FinishAllWatchers(core_->watchers(), absl::UnavailableError("the server is shutting down"));
}

void ScanCleanService::Stop() { core_->Stop(); }

ServiceStats ScanCleanService::stats() const { return core_->Stats(); }

std::string ScanCleanService::MetricsText() const { return RenderMetrics(*core_); }

grpc::ServerUnaryReactor* ScanCleanService::CreateSession(grpc::CallbackServerContext* context,
                                                          const v1::CreateSessionRequest* request,
                                                          v1::SessionInfo* response) {
  return CreateSessionCall(core_.get(), context, request, response);
}

grpc::ServerUnaryReactor* ScanCleanService::ListSessions(grpc::CallbackServerContext* context,
                                                         const v1::ListSessionsRequest* request,
                                                         v1::ListSessionsResponse* response) {
  return ListSessionsCall(core_.get(), context, request, response);
}

grpc::ServerUnaryReactor* ScanCleanService::GetSession(grpc::CallbackServerContext* context,
                                                       const v1::GetSessionRequest* request,
                                                       v1::SessionInfo* response) {
  return GetSessionCall(core_.get(), context, request, response);
}

grpc::ServerUnaryReactor* ScanCleanService::DeleteSession(grpc::CallbackServerContext* context,
                                                          const v1::DeleteSessionRequest* request,
                                                          v1::DeleteSessionResponse*) {
  return DeleteSessionCall(core_.get(), context, request);
}

grpc::ServerReadReactor<v1::UploadRequest>* ScanCleanService::Upload(
    grpc::CallbackServerContext* context, v1::UploadResponse* response) {
  return NewUploadReactor(core_.get(), context, response);
}

grpc::ServerWriteReactor<v1::DownloadChunk>* ScanCleanService::Download(
    grpc::CallbackServerContext* context, const v1::DownloadRequest* request) {
  return NewDownloadReactor(core_.get(), context, request);
}

grpc::ServerBidiReactor<v1::ToolRequest, v1::ToolResponse>* ScanCleanService::Edit(
    grpc::CallbackServerContext* context) {
  return NewEditReactor(core_.get(), context);
}

grpc::ServerUnaryReactor* ScanCleanService::Apply(grpc::CallbackServerContext* context,
                                                  const v1::ToolRequest* request,
                                                  v1::ToolResponse* response) {
  return ApplyCall(core_.get(), context, request, response);
}

grpc::ServerUnaryReactor* ScanCleanService::ListTools(grpc::CallbackServerContext* context,
                                                      const v1::ListToolsRequest*,
                                                      v1::ListToolsResponse* response) {
  return ListToolsCall(core_.get(), context, response);
}

grpc::ServerUnaryReactor* ScanCleanService::Undo(grpc::CallbackServerContext* context,
                                                 const v1::UndoRequest* request,
                                                 v1::ToolResponse* response) {
  return UndoRedoCall(core_.get(), context, request, response, /*redo=*/false);
}

grpc::ServerUnaryReactor* ScanCleanService::Redo(grpc::CallbackServerContext* context,
                                                 const v1::UndoRequest* request,
                                                 v1::ToolResponse* response) {
  return UndoRedoCall(core_.get(), context, request, response, /*redo=*/true);
}

grpc::ServerUnaryReactor* ScanCleanService::Select(grpc::CallbackServerContext* context,
                                                   const v1::SelectRequest* request,
                                                   v1::SelectResponse* response) {
  return SelectCall(core_.get(), context, request, response);
}

grpc::ServerUnaryReactor* ScanCleanService::UpdatePresence(grpc::CallbackServerContext* context,
                                                           const v1::PresenceRequest* request,
                                                           v1::PresenceResponse* response) {
  return UpdatePresenceCall(core_.get(), context, request, response);
}

grpc::ServerWriteReactor<v1::WatchEvent>* ScanCleanService::Watch(
    grpc::CallbackServerContext* context, const v1::WatchRequest* request) {
  return NewWatchReactor(core_.get(), context, request);
}

grpc::ServerWriteReactor<v1::ClassifyOutliersChunk>* ScanCleanService::ClassifyOutliers(
    grpc::CallbackServerContext* context, const v1::ClassifyOutliersRequest* request) {
  return NewClassifyReactor(core_.get(), context, request);
}

grpc::ServerWriteReactor<v1::BackupChunk>* ScanCleanService::Backup(
    grpc::CallbackServerContext* context, const v1::BackupRequest*) {
  return NewBackupReactor(core_.get(), context);
}

}  // namespace scanclean::service
