// The calls of ScanCleanService, one function (unary) or reactor factory (streams) each, over
// the shared ServiceCore. Each streaming reactor lives in its own file and deletes itself in
// OnDone.
#ifndef SCANCLEAN_SERVER_SERVICE_CALLS_H_
#define SCANCLEAN_SERVER_SERVICE_CALLS_H_

#include <grpcpp/grpcpp.h>

#include <string>
#include <string_view>

#include "scanclean/v1/scanclean.grpc.pb.h"
#include "server/service/service_core.h"

namespace scanclean::service {

// session_calls.cc
// A name for a session created without one: `hint` (or "scan"), the time and a counter.
std::string NewSessionName(std::string_view hint);
// PERMISSION_DENIED for a new session named `name` outside the caller's session pattern.
absl::Status NameOutsidePattern(std::string_view field, std::string_view name);
grpc::ServerUnaryReactor* CreateSessionCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                            const v1::CreateSessionRequest* request,
                                            v1::SessionInfo* response);
grpc::ServerUnaryReactor* ListSessionsCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                           const v1::ListSessionsRequest* request,
                                           v1::ListSessionsResponse* response);
grpc::ServerUnaryReactor* GetSessionCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                         const v1::GetSessionRequest* request,
                                         v1::SessionInfo* response);
grpc::ServerUnaryReactor* DeleteSessionCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                            const v1::DeleteSessionRequest* request);

// tool_calls.cc
grpc::ServerUnaryReactor* ApplyCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                    const v1::ToolRequest* request, v1::ToolResponse* response);
grpc::ServerUnaryReactor* UndoRedoCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                       const v1::UndoRequest* request, v1::ToolResponse* response,
                                       bool redo);
grpc::ServerUnaryReactor* SelectCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                     const v1::SelectRequest* request,
                                     v1::SelectResponse* response);
grpc::ServerUnaryReactor* ListToolsCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                        v1::ListToolsResponse* response);
// Records the caller's presence and relays the session's list to its watchers (no strand:
// it never waits for the session's edits).
grpc::ServerUnaryReactor* UpdatePresenceCall(ServiceCore* core,
                                             grpc::CallbackServerContext* context,
                                             const v1::PresenceRequest* request,
                                             v1::PresenceResponse* response);

// upload_reactor.cc, download_reactor.cc, edit_reactor.cc, watch_reactor.cc,
// classify_reactor.cc
grpc::ServerReadReactor<v1::UploadRequest>* NewUploadReactor(ServiceCore* core,
                                                             grpc::CallbackServerContext* context,
                                                             v1::UploadResponse* response);
grpc::ServerWriteReactor<v1::DownloadChunk>* NewDownloadReactor(
    ServiceCore* core, grpc::CallbackServerContext* context, const v1::DownloadRequest* request);
grpc::ServerBidiReactor<v1::ToolRequest, v1::ToolResponse>* NewEditReactor(
    ServiceCore* core, grpc::CallbackServerContext* context);
grpc::ServerWriteReactor<v1::WatchEvent>* NewWatchReactor(ServiceCore* core,
                                                          grpc::CallbackServerContext* context,
                                                          const v1::WatchRequest* request);
// backup_reactor.cc
grpc::ServerWriteReactor<v1::BackupChunk>* NewBackupReactor(ServiceCore* core,
                                                            grpc::CallbackServerContext* context);
grpc::ServerWriteReactor<v1::ClassifyOutliersChunk>* NewClassifyReactor(
    ServiceCore* core, grpc::CallbackServerContext* context,
    const v1::ClassifyOutliersRequest* request);

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_CALLS_H_
