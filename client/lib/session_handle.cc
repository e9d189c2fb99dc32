#include "client/lib/session_handle.h"

#include <algorithm>
#include <bit>
#include <cstring>
#include <fstream>
#include <iterator>
#include <sstream>
#include <utility>

#include "absl/strings/str_cat.h"
#include "client/lib/edit_stream.h"
#include "proto/wire/wire_codec.h"
#include "server/core/status_util.h"

namespace scanclean::client {

absl::Status FromGrpcStatus(const grpc::Status& status) {
  if (status.ok()) return absl::OkStatus();
  return absl::Status(static_cast<absl::StatusCode>(status.error_code()), status.error_message());
}

SessionHandle::SessionHandle(std::shared_ptr<grpc::Channel> channel, const v1::SessionInfo& info)
    : channel_(std::move(channel)),
      stub_(v1::ScanClean::NewStub(channel_)),
      id_(info.id()),
      name_(info.name()) {}

absl::StatusOr<SessionHandle> SessionHandle::Create(std::shared_ptr<grpc::Channel> channel,
                                                    std::string name,
                                                    const v1::SampleScan* sample) {
  auto stub = v1::ScanClean::NewStub(channel);
  v1::CreateSessionRequest request;
  request.set_name(std::move(name));
  if (sample != nullptr) *request.mutable_sample() = *sample;
  v1::SessionInfo info;
  grpc::ClientContext context;
  if (grpc::Status s = stub->CreateSession(&context, request, &info); !s.ok()) {
    return FromGrpcStatus(s);
  }
  return SessionHandle(std::move(channel), info);
}

absl::StatusOr<SessionHandle> SessionHandle::UploadBytes(std::shared_ptr<grpc::Channel> channel,
                                                         std::string_view bytes,
                                                         std::string file_name, std::string name,
                                                         std::size_t chunk_bytes) {
  auto stub = v1::ScanClean::NewStub(channel);
  grpc::ClientContext context;
  v1::UploadResponse response;
  std::unique_ptr<grpc::ClientWriter<v1::UploadRequest>> writer = stub->Upload(&context, &response);
  v1::UploadRequest header;
  header.mutable_header()->set_name(std::move(name));
  header.mutable_header()->set_file_name(std::move(file_name));
  header.mutable_header()->set_total_bytes(bytes.size());
  bool ok = writer->Write(header);
  chunk_bytes = std::max<std::size_t>(1, chunk_bytes);
  for (std::size_t offset = 0; ok && offset < bytes.size(); offset += chunk_bytes) {
    v1::UploadRequest part;
    part.set_data(std::string(bytes.substr(offset, chunk_bytes)));
    ok = writer->Write(part);
  }
  writer->WritesDone();
  if (grpc::Status s = writer->Finish(); !s.ok()) return FromGrpcStatus(s);
  return SessionHandle(std::move(channel), response.session());
}

absl::StatusOr<SessionHandle> SessionHandle::UploadFile(std::shared_ptr<grpc::Channel> channel,
                                                        const std::string& path, std::string name,
                                                        std::size_t chunk_bytes) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path));
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::size_t slash = path.find_last_of('/');
  std::string file_name = slash == std::string::npos ? path : path.substr(slash + 1);
  return UploadBytes(std::move(channel), bytes, std::move(file_name), std::move(name), chunk_bytes);
}

absl::StatusOr<SessionHandle> SessionHandle::Open(std::shared_ptr<grpc::Channel> channel,
                                                  std::string id_or_name) {
  auto stub = v1::ScanClean::NewStub(channel);
  v1::GetSessionRequest request;
  request.set_session(std::move(id_or_name));
  v1::SessionInfo info;
  grpc::ClientContext context;
  if (grpc::Status s = stub->GetSession(&context, request, &info); !s.ok()) {
    return FromGrpcStatus(s);
  }
  return SessionHandle(std::move(channel), info);
}

absl::StatusOr<std::vector<v1::ToolDescription>> ListTools(
    const std::shared_ptr<grpc::Channel>& channel) {
  std::unique_ptr<v1::ScanClean::Stub> stub = v1::ScanClean::NewStub(channel);
  grpc::ClientContext context;
  v1::ListToolsResponse response;
  if (grpc::Status s = stub->ListTools(&context, v1::ListToolsRequest(), &response); !s.ok()) {
    return FromGrpcStatus(s);
  }
  return std::vector<v1::ToolDescription>(response.tools().begin(), response.tools().end());
}

absl::StatusOr<v1::SessionInfo> SessionHandle::Info() const {
  v1::GetSessionRequest request;
  request.set_session(id_);
  v1::SessionInfo info;
  grpc::ClientContext context;
  if (grpc::Status s = stub_->GetSession(&context, request, &info); !s.ok()) {
    return FromGrpcStatus(s);
  }
  return info;
}

void FillToolRequest(std::string_view session, std::uint64_t request_id, const std::string& tool,
                     const SessionHandle::Params& params, const Scope& scope,
                     std::string_view client, v1::ToolRequest* out) {
  out->set_session(std::string(session));
  out->set_request_id(request_id);
  out->set_tool(tool);
  for (const auto& [k, v] : params) (*out->mutable_params())[k] = v;
  switch (scope.kind) {
    case Scope::Kind::kParams:
      break;
    case Scope::Kind::kAll:
      out->mutable_scope()->set_all(true);
      break;
    case Scope::Kind::kSelection:
      out->mutable_scope()->set_selection(true);
      break;
    case Scope::Kind::kBrush:
      wire::ToProto(scope.brush, out->mutable_scope()->mutable_brush());
      break;
  }
  out->set_client(std::string(client));
}

absl::StatusOr<ToolResult> SessionHandle::Apply(const std::string& tool, const Params& params,
                                                const Scope& scope) const {
  v1::ToolRequest request;
  FillToolRequest(id_, 0, tool, params, scope, client_, &request);
  v1::ToolResponse response;
  grpc::ClientContext context;
  if (grpc::Status s = stub_->Apply(&context, request, &response); !s.ok()) {
    return FromGrpcStatus(s);
  }
  return FromToolResponse(response);
}

absl::StatusOr<ToolResult> SessionHandle::Undo() const {
  v1::UndoRequest request;
  request.set_session(id_);
  request.set_client(client_);
  v1::ToolResponse response;
  grpc::ClientContext context;
  if (grpc::Status s = stub_->Undo(&context, request, &response); !s.ok()) {
    return FromGrpcStatus(s);
  }
  return FromToolResponse(response);
}

absl::StatusOr<ToolResult> SessionHandle::Redo() const {
  v1::UndoRequest request;
  request.set_session(id_);
  request.set_client(client_);
  v1::ToolResponse response;
  grpc::ClientContext context;
  if (grpc::Status s = stub_->Redo(&context, request, &response); !s.ok()) {
    return FromGrpcStatus(s);
  }
  return FromToolResponse(response);
}

namespace {

// Appends `bytes` (LE values of T) to `out`, which must then hold `expected` values.
template <typename T>
absl::Status AppendPacked(const std::string& bytes, std::size_t points, const char* field,
                          std::vector<T>* out) {
  if (bytes.size() != points * sizeof(T)) {
    return absl::DataLossError(absl::StrCat("ClassifyOutliersChunk.", field, ": ", bytes.size(),
                                            " bytes for ", points, " points"));
  }
  const std::size_t at = out->size();
  out->resize(at + points);
  if (points > 0) std::memcpy(out->data() + at, bytes.data(), bytes.size());
  return absl::OkStatus();
}

}  // namespace

absl::Status AppendOutlierChunk(const v1::ClassifyOutliersChunk& chunk, bool first,
                                OutlierPreview* preview) {
  static_assert(std::endian::native == std::endian::little,
                "the score chunks are memcpy'd from the little-endian wire layout");
  if (first) {
    preview->version = chunk.version();
    preview->would_remove = chunk.would_remove();
    preview->cached = chunk.cached();
    preview->milliseconds = chunk.milliseconds();
    preview->stats.insert(chunk.stats().begin(), chunk.stats().end());
    preview->ids.reserve(chunk.count());
  }
  if (chunk.offset() != preview->ids.size()) {
    return absl::DataLossError(absl::StrCat("ClassifyOutliersChunk.offset: ", chunk.offset(),
                                            ", expected ", preview->ids.size()));
  }
  const std::size_t n = chunk.points();
  if (auto s = AppendPacked(chunk.ids(), n, "ids", &preview->ids); !s.ok()) return s;
  if (auto s = AppendPacked(chunk.plane(), n, "plane", &preview->plane); !s.ok()) return s;
  if (auto s = AppendPacked(chunk.miniball(), n, "miniball", &preview->miniball); !s.ok()) return s;
  if (auto s = AppendPacked(chunk.reciprocity(), n, "reciprocity", &preview->reciprocity);
      !s.ok()) {
    return s;
  }
  if (auto s = AppendPacked(chunk.statistical(), n, "statistical", &preview->statistical);
      !s.ok()) {
    return s;
  }
  if (!chunk.combined().empty() || !preview->combined.empty()) {
    if (auto s = AppendPacked(chunk.combined(), n, "combined", &preview->combined); !s.ok())
      return s;
  }
  return absl::OkStatus();
}

absl::StatusOr<OutlierPreview> SessionHandle::ClassifyOutliers(const Params& params,
                                                               const Scope& scope,
                                                               bool with_combined) const {
  v1::ToolRequest as_tool;
  FillToolRequest(id_, 0, "outliers", params, scope, client_, &as_tool);
  v1::ClassifyOutliersRequest request;
  request.set_session(id_);
  request.set_client(client_);
  *request.mutable_params() = as_tool.params();
  if (as_tool.has_scope()) *request.mutable_scope() = as_tool.scope();
  request.set_with_combined(with_combined);
  grpc::ClientContext context;
  std::unique_ptr<grpc::ClientReader<v1::ClassifyOutliersChunk>> reader =
      stub_->ClassifyOutliers(&context, request);
  OutlierPreview preview;
  v1::ClassifyOutliersChunk chunk;
  std::uint64_t count = 0;
  bool first = true;
  absl::Status status;
  while (reader->Read(&chunk)) {
    if (first) count = chunk.count();
    status = AppendOutlierChunk(chunk, first, &preview);
    first = false;
    if (!status.ok()) {
      context.TryCancel();
      break;
    }
  }
  const grpc::Status final_status = reader->Finish();
  if (!status.ok()) return status;
  if (!final_status.ok()) return FromGrpcStatus(final_status);
  if (first) return absl::DataLossError("ClassifyOutliers: the stream ended without an answer");
  if (preview.ids.size() != count) {
    return absl::DataLossError(absl::StrCat("ClassifyOutliers: ", preview.ids.size(),
                                            " points received, ", count, " announced"));
  }
  if (with_combined && preview.combined.size() != count) {
    return absl::DataLossError("ClassifyOutliers: the combined scores are missing");
  }
  return preview;
}

absl::StatusOr<std::uint32_t> SessionHandle::UpdatePresence(const std::string& label,
                                                            const Brush* brush, bool leave) const {
  v1::PresenceRequest request;
  request.set_session(id_);
  request.set_client(client_);
  request.set_label(label);
  request.set_leave(leave);
  if (brush != nullptr) wire::ToProto(*brush, request.mutable_brush());
  v1::PresenceResponse response;
  grpc::ClientContext context;
  if (grpc::Status s = stub_->UpdatePresence(&context, request, &response); !s.ok()) {
    return FromGrpcStatus(s);
  }
  return response.clients();
}

absl::StatusOr<std::uint64_t> SessionHandle::Select(SelectAction action, const Brush& brush) const {
  v1::SelectRequest request;
  request.set_session(id_);
  request.set_client(client_);
  switch (action) {
    case SelectAction::kAdd:
      request.set_op(v1::SELECT_OP_ADD);
      break;
    case SelectAction::kSubtract:
      request.set_op(v1::SELECT_OP_SUBTRACT);
      break;
    case SelectAction::kClear:
      request.set_op(v1::SELECT_OP_CLEAR);
      break;
    case SelectAction::kInvert:
      request.set_op(v1::SELECT_OP_INVERT);
      break;
  }
  if (action == SelectAction::kAdd || action == SelectAction::kSubtract) {
    wire::ToProto(brush, request.mutable_brush());
  }
  v1::SelectResponse response;
  grpc::ClientContext context;
  if (grpc::Status s = stub_->Select(&context, request, &response); !s.ok()) {
    return FromGrpcStatus(s);
  }
  return response.selected();
}

absl::StatusOr<std::string> SessionHandle::DownloadBytes(PointFormat format, bool ascii) const {
  v1::DownloadRequest request;
  request.set_session(id_);
  request.set_format(wire::ToProto(format));
  request.set_ascii(ascii);
  grpc::ClientContext context;
  std::unique_ptr<grpc::ClientReader<v1::DownloadChunk>> reader =
      stub_->Download(&context, request);
  std::string data;
  v1::DownloadChunk chunk;
  bool first = true;
  while (reader->Read(&chunk)) {
    if (first) data.reserve(chunk.total_bytes());
    first = false;
    data.append(chunk.data());
  }
  if (grpc::Status s = reader->Finish(); !s.ok()) return FromGrpcStatus(s);
  return data;
}

absl::Status SessionHandle::DownloadToFile(const std::string& path, PointFormat format,
                                           bool ascii) const {
  if (format == PointFormat::kUnknown) format = FormatFromPath(path);
  if (format == PointFormat::kUnknown) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": unknown file extension"));
  }
  absl::StatusOr<std::string> data = DownloadBytes(format, ascii);
  if (!data.ok()) return data.status();
  std::ofstream out(path, std::ios::binary);
  out.write(data->data(), static_cast<std::streamsize>(data->size()));
  if (!out) return absl::InternalError(absl::StrCat("cannot write ", path));
  return absl::OkStatus();
}

absl::Status SessionHandle::Delete() const {
  v1::DeleteSessionRequest request;
  request.set_session(id_);
  v1::DeleteSessionResponse response;
  grpc::ClientContext context;
  return FromGrpcStatus(stub_->DeleteSession(&context, request, &response));
}

// --- WatchStream ---------------------------------------------------------------------------

WatchStream::WatchStream(std::shared_ptr<grpc::Channel> channel, std::string session,
                         std::uint64_t from_version)
    : stub_(v1::ScanClean::NewStub(channel)),
      session_(std::move(session)),
      from_version_(from_version) {
  thread_ = std::thread([this] { Run(); });
}

WatchStream::~WatchStream() {
  Cancel();
  if (thread_.joinable()) thread_.join();
}

void WatchStream::Cancel() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    paused_ = false;
  }
  cv_.notify_all();
  context_.TryCancel();
}

void WatchStream::Pause() {
  std::lock_guard<std::mutex> lock(mu_);
  paused_ = true;
}

void WatchStream::Resume() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    paused_ = false;
  }
  cv_.notify_all();
}

void WatchStream::Run() {
  v1::WatchRequest request;
  request.set_session(session_);
  request.set_from_version(from_version_);
  std::unique_ptr<grpc::ClientReader<v1::WatchEvent>> reader = stub_->Watch(&context_, request);
  v1::WatchEvent event;
  for (;;) {
    {
      std::unique_lock<std::mutex> lock(mu_);
      cv_.wait(lock, [this] { return !paused_; });
    }
    if (!reader->Read(&event)) break;
    std::lock_guard<std::mutex> lock(mu_);
    if (event.has_delta()) delta_versions_.push_back(event.delta().version());
    if (event.has_presence()) {
      presence_.assign(event.presence().clients().begin(), event.presence().clients().end());
      ++presence_events_;
    }
    if (event.has_progress()) {
      constexpr std::size_t kKeptProgress = 64;
      progress_[event.progress().request_id()] = event.progress();
      if (progress_.size() > kKeptProgress) progress_.erase(progress_.begin());
    }
    absl::Status s = replica_.Apply(event);
    if (!s.ok() && status_.ok()) status_ = s;
    cv_.notify_all();
  }
  grpc::Status final_status = reader->Finish();
  std::lock_guard<std::mutex> lock(mu_);
  if (status_.ok()) status_ = FromGrpcStatus(final_status);
  ended_ = true;
  cv_.notify_all();
}

bool WatchStream::WaitForVersion(std::uint64_t version, std::chrono::milliseconds timeout) {
  std::unique_lock<std::mutex> lock(mu_);
  return cv_.wait_for(lock, timeout, [&] { return replica_.Matches(version) || ended_; }) &&
         replica_.Matches(version);
}

void WatchStream::WithReplica(const std::function<void(const Replica&)>& fn) const {
  std::lock_guard<std::mutex> lock(mu_);
  fn(replica_);
}

std::vector<v1::ClientPresence> WatchStream::presence() const {
  std::lock_guard<std::mutex> lock(mu_);
  return presence_;
}

std::uint64_t WatchStream::presence_events() const {
  std::lock_guard<std::mutex> lock(mu_);
  return presence_events_;
}

std::optional<v1::ProgressEvent> WatchStream::progress(std::uint64_t request_id) const {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = progress_.find(request_id);
  if (it == progress_.end()) return std::nullopt;
  return it->second;
}

std::vector<std::uint64_t> WatchStream::delta_versions() const {
  std::lock_guard<std::mutex> lock(mu_);
  return delta_versions_;
}

absl::Status WatchStream::status() const {
  std::lock_guard<std::mutex> lock(mu_);
  return status_;
}

bool WatchStream::ended() const {
  std::lock_guard<std::mutex> lock(mu_);
  return ended_;
}

}  // namespace scanclean::client
