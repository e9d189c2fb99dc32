#include "client/cli/remote_backend.h"

#include <grpcpp/grpcpp.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>
#include <system_error>
#include <thread>
#include <utility>

#include "absl/strings/str_cat.h"
#include "client/cli/backup_writer.h"
#include "client/cli/scored_points.h"
#include "client/lib/replica.h"
#include "client/lib/session_handle.h"
#include "proto/wire/wire_codec.h"
#include "scanclean/v1/scanclean.grpc.pb.h"
#include "server/core/io/file_bytes.h"
#include "server/core/io/point_file.h"
#include "server/tools/outliers/outliers.h"

namespace scanclean::cli {
namespace {

namespace v1 = ::scanclean::v1;

constexpr std::size_t kUploadPieceBytes = 1u << 20;

class Stopwatch {
 public:
  double ms() const {
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start_)
        .count();
  }

 private:
  std::chrono::steady_clock::time_point start_ = std::chrono::steady_clock::now();
};

// Cancels `context` once `interrupter` is cancelled (Ctrl-C under a Progress), for as long as
// this object lives. Blocking calls cannot poll, so a small thread does.
class CancelWhenInterrupted {
 public:
  CancelWhenInterrupted(grpc::ClientContext* context, const Interrupter* interrupter)
      : context_(context), interrupter_(interrupter) {
    if (interrupter_ == nullptr) return;
    thread_ = std::thread([this] {
      while (!done_.load()) {
        if (interrupter_->cancelled()) {
          context_->TryCancel();
          return;
        }
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
      }
    });
  }
  ~CancelWhenInterrupted() {
    done_.store(true);
    if (thread_.joinable()) thread_.join();
  }
  CancelWhenInterrupted(const CancelWhenInterrupted&) = delete;
  CancelWhenInterrupted& operator=(const CancelWhenInterrupted&) = delete;

 private:
  grpc::ClientContext* context_;
  const Interrupter* interrupter_;
  std::atomic<bool> done_{false};
  std::thread thread_;
};

absl::Status FromGrpc(const grpc::Status& status) { return client::FromGrpcStatus(status); }

// A cancelled call reads CANCELLED whatever the transport said.
absl::Status CallStatus(const grpc::Status& status, const Interrupter* interrupter) {
  if (!status.ok() && WasCancelled(interrupter)) return absl::CancelledError("cancelled");
  return FromGrpc(status);
}

Eigen::Vector3d FromVec(const v1::Vec3& v) { return {v.x(), v.y(), v.z()}; }

EditResult ToEditResult(const std::string& session, std::string tool, const v1::ToolResponse& r,
                        double ms) {
  EditResult out;
  out.session = session;
  out.tool = std::move(tool);
  out.version = r.version();
  out.removed = r.removed();
  out.changed = r.changed();
  out.added = r.added();
  out.points = r.point_count();
  out.ms = ms;
  out.stats.insert(r.stats().begin(), r.stats().end());
  return out;
}

class RemoteBackendImpl : public RemoteBackend {
 public:
  RemoteBackendImpl(std::string target, std::shared_ptr<grpc::Channel> channel)
      : target_(std::move(target)),
        channel_(std::move(channel)),
        stub_(v1::ScanClean::NewStub(channel_)) {
    WaitForStartingServer(*channel_);
  }

  const std::string& target() const override { return target_; }

  absl::StatusOr<ImportResult> Import(const std::string& file, const std::string& name,
                                      const Interrupter* interrupter) override {
    const Stopwatch watch;
    std::error_code ec;
    if (!std::filesystem::is_regular_file(file, ec)) {
      return absl::NotFoundError(absl::StrCat(file, ": no such file"));
    }
    const std::uint64_t total = std::filesystem::file_size(file, ec);
    std::ifstream in(file, std::ios::binary);
    if (!in) return absl::NotFoundError(absl::StrCat(file, ": cannot open"));

    // Without a name, the file's stem made unique as in embedded mode (the server's own
    // default name would carry a timestamp).
    std::string chosen = name;
    if (chosen.empty()) {
      const std::string stem = std::filesystem::path(file).stem().string();
      chosen = stem.empty() ? "scan" : stem;
      absl::StatusOr<std::vector<SessionEntry>> sessions = ListSessions();
      if (!sessions.ok()) return sessions.status();
      const auto taken = [&](const std::string& candidate) {
        return std::any_of(sessions->begin(), sessions->end(),
                           [&](const SessionEntry& e) { return e.name == candidate; });
      };
      for (int suffix = 2; taken(chosen); ++suffix) chosen = absl::StrCat(stem, "-", suffix);
    }

    grpc::ClientContext context;
    const CancelWhenInterrupted cancel(&context, interrupter);
    v1::UploadResponse response;
    std::unique_ptr<grpc::ClientWriter<v1::UploadRequest>> writer =
        stub_->Upload(&context, &response);
    v1::UploadRequest header;
    header.mutable_header()->set_name(chosen);
    header.mutable_header()->set_file_name(std::filesystem::path(file).filename().string());
    header.mutable_header()->set_total_bytes(total);
    bool ok = writer->Write(header);
    std::string piece(kUploadPieceBytes, '\0');
    std::uint64_t sent = 0;
    ReportProgress(interrupter, "upload", 0.0);
    while (ok && in) {
      in.read(piece.data(), static_cast<std::streamsize>(piece.size()));
      const std::streamsize got = in.gcount();
      if (got <= 0) break;
      v1::UploadRequest part;
      part.set_data(piece.data(), static_cast<std::size_t>(got));
      ok = writer->Write(part);
      sent += static_cast<std::uint64_t>(got);
      if (total > 0)
        ReportProgress(interrupter, "upload",
                       static_cast<double>(sent) / static_cast<double>(total));
      if (WasCancelled(interrupter)) {
        context.TryCancel();  // before WritesDone: the server must not parse a cut-off file
        break;
      }
    }
    if (ok && in.bad()) {
      context.TryCancel();
      (void)writer->Finish();
      return absl::DataLossError(absl::StrCat(file, ": read error"));
    }
    writer->WritesDone();
    if (absl::Status s = CallStatus(writer->Finish(), interrupter); !s.ok()) return s;
    ImportResult out;
    out.session = response.session().id();
    out.name = response.session().name();
    out.points = response.session().point_count();
    out.version = response.session().version();
    out.dropped_invalid = response.dropped_invalid();
    out.format = response.format_detail();
    out.warnings.assign(response.warnings().begin(), response.warnings().end());
    out.ms = watch.ms();
    return out;
  }

  absl::StatusOr<ExportResult> Export(const std::string& session, const std::string& file,
                                      bool ascii, const Interrupter* interrupter) override {
    const Stopwatch watch;
    const PointFormat format = FormatFromPath(file);
    if (absl::Status s = CheckOutputPath(file); !s.ok()) return s;
    absl::StatusOr<v1::SessionInfo> info = GetInfo(session);
    if (!info.ok()) return info.status();

    v1::DownloadRequest request;
    request.set_session(info->id());
    request.set_format(wire::ToProto(format));
    request.set_ascii(ascii);
    grpc::ClientContext context;
    const CancelWhenInterrupted cancel(&context, interrupter);
    std::unique_ptr<grpc::ClientReader<v1::DownloadChunk>> reader =
        stub_->Download(&context, request);
    // Written next to the target and renamed at the end: a failed download leaves no file.
    const std::string partial = file + ".part";
    std::ofstream out_file(partial, std::ios::binary | std::ios::trunc);
    if (!out_file) {
      const int err = errno;
      context.TryCancel();
      (void)reader->Finish();
      return FileSystemError(file, "cannot create", err);
    }
    v1::DownloadChunk chunk;
    std::uint64_t total = 0;
    std::uint64_t received = 0;
    bool first = true;
    ExportResult out;
    ReportProgress(interrupter, "download", 0.0);
    while (reader->Read(&chunk)) {
      if (first) {
        total = chunk.total_bytes();
        out.version = chunk.version();
        out.report = wire::FromProto(chunk.summary());
      }
      first = false;
      out_file.write(chunk.data().data(), static_cast<std::streamsize>(chunk.data().size()));
      received += chunk.data().size();
      if (total > 0) {
        ReportProgress(interrupter, "download",
                       std::min(1.0, static_cast<double>(received) / static_cast<double>(total)));
      }
    }
    const absl::Status status = CallStatus(reader->Finish(), interrupter);
    const bool written = static_cast<bool>(out_file);
    const int write_errno = errno;
    out_file.close();
    std::error_code ec;
    if (!status.ok()) {
      std::filesystem::remove(partial, ec);
      return status;
    }
    if (!written || !out_file) {
      std::filesystem::remove(partial, ec);
      return FileSystemError(file, "write failed", write_errno != 0 ? write_errno : EIO);
    }
    std::filesystem::rename(partial, file, ec);
    if (ec) {
      std::filesystem::remove(partial, ec);
      return FileSystemError(file, "write failed", ec.value());
    }
    out.session = info->id();
    out.file = file;
    out.points = info->point_count();
    out.bytes = std::filesystem::file_size(file, ec);
    out.ms = watch.ms();
    return out;
  }

  absl::StatusOr<std::vector<SessionEntry>> ListSessions() override {
    v1::ListSessionsRequest request;
    std::vector<SessionEntry> out;
    do {  // page by page, until the server gives no next page
      v1::ListSessionsResponse response;
      grpc::ClientContext context;
      if (absl::Status s = FromGrpc(stub_->ListSessions(&context, request, &response)); !s.ok())
        return s;
      for (const v1::SessionInfo& s : response.sessions()) {
        out.push_back(
            {s.id(), s.name(), static_cast<std::size_t>(s.point_count()), s.version(), s.damage()});
      }
      request.set_page_token(response.next_page_token());
    } while (!request.page_token().empty());
    return out;
  }

  absl::StatusOr<BackupResult> Backup(const std::string& dir) override {
    const Stopwatch watch;
    grpc::ClientContext context;
    v1::BackupRequest request;
    std::unique_ptr<grpc::ClientReader<v1::BackupChunk>> reader = stub_->Backup(&context, request);
    BackupWriter writer(dir);
    if (absl::Status s = writer.Begin(); !s.ok()) {
      context.TryCancel();
      reader->Finish();
      return s;
    }
    v1::BackupChunk chunk;
    absl::Status failed = absl::OkStatus();
    while (failed.ok() && reader->Read(&chunk)) failed = writer.Add(chunk);
    if (!failed.ok()) context.TryCancel();
    const absl::Status status = FromGrpc(reader->Finish());
    if (!failed.ok()) return failed;
    if (!status.ok()) return status;
    if (absl::Status s = writer.End(); !s.ok()) return s;
    BackupResult out = writer.result();
    out.ms = watch.ms();
    return out;
  }

  absl::Status DeleteSession(const std::string& session) override {
    v1::DeleteSessionRequest request;
    request.set_session(session);
    v1::DeleteSessionResponse response;
    grpc::ClientContext context;
    return FromGrpc(stub_->DeleteSession(&context, request, &response));
  }

  absl::StatusOr<InfoResult> Info(const std::string& session) override {
    const Stopwatch watch;
    absl::StatusOr<v1::SessionInfo> info = GetInfo(session);
    if (!info.ok()) return info.status();
    InfoResult out;
    out.id = info->id();
    out.name = info->name();
    out.points = info->point_count();
    out.version = info->version();
    if (info->point_count() > 0 && info->has_bounds()) {
      out.bounds =
          Eigen::AlignedBox3d(FromVec(info->bounds().min()), FromVec(info->bounds().max()));
    }
    for (const v1::Attribute& a : info->schema().attributes()) {
      absl::StatusOr<ScalarType> type = wire::FromProto(a.type(), "schema.attributes.type");
      if (!type.ok()) return type.status();
      out.attributes.push_back({a.name(), *type});
    }
    out.has_normals = info->schema().has_normals();
    out.has_colors = info->schema().has_colors();
    out.has_radii = info->schema().has_radii();
    out.undo_depth = info->undo_depth();
    out.redo_depth = info->redo_depth();
    absl::StatusOr<std::size_t> selected = SelectionSize(*info);
    if (!selected.ok()) return selected.status();
    out.selected = *selected;
    out.ms = watch.ms();
    return out;
  }

  absl::StatusOr<EditResult> ApplyTool(const std::string& session, const ToolRequest& request,
                                       const Interrupter* interrupter) override {
    const Stopwatch watch;
    absl::StatusOr<v1::SessionInfo> info = GetInfo(session);
    if (!info.ok()) return info.status();
    v1::ToolRequest wire_request;
    wire_request.set_session(info->id());
    wire_request.set_tool(request.tool);
    wire_request.set_client(kCliClient);
    for (const auto& [key, value] : request.params) (*wire_request.mutable_params())[key] = value;
    switch (request.scope.kind) {
      case ToolScope::Kind::kAll:
        // A scope the request did not name stays unnamed: the server applies the tool's policy.
        if (!request.scope.implicit) wire_request.mutable_scope()->set_all(true);
        break;
      case ToolScope::Kind::kBrush:
        wire::ToProto(request.scope.brush, wire_request.mutable_scope()->mutable_brush());
        break;
      case ToolScope::Kind::kSelection:
        wire_request.mutable_scope()->set_selection(true);
        break;
    }
    v1::ToolResponse response;
    grpc::ClientContext context;
    const CancelWhenInterrupted cancel(&context, interrupter);
    if (absl::Status s = CallStatus(stub_->Apply(&context, wire_request, &response), interrupter);
        !s.ok()) {
      return s;
    }
    return ToEditResult(info->id(), request.tool, response, watch.ms());
  }

  absl::StatusOr<SelectResult> Select(const std::string& session,
                                      const SelectRequest& request) override {
    const Stopwatch watch;
    absl::StatusOr<v1::SessionInfo> info = GetInfo(session);
    if (!info.ok()) return info.status();
    v1::SelectRequest wire_request;
    wire_request.set_session(info->id());
    wire_request.set_client(kCliClient);
    switch (request.op) {
      case SelectRequest::Op::kAdd:
        wire_request.set_op(v1::SELECT_OP_ADD);
        wire::ToProto(request.brush, wire_request.mutable_brush());
        break;
      case SelectRequest::Op::kSubtract:
        wire_request.set_op(v1::SELECT_OP_SUBTRACT);
        wire::ToProto(request.brush, wire_request.mutable_brush());
        break;
      case SelectRequest::Op::kClear:
        wire_request.set_op(v1::SELECT_OP_CLEAR);
        break;
      case SelectRequest::Op::kInvert:
        wire_request.set_op(v1::SELECT_OP_INVERT);
        break;
    }
    v1::SelectResponse response;
    grpc::ClientContext context;
    if (absl::Status s = FromGrpc(stub_->Select(&context, wire_request, &response)); !s.ok())
      return s;
    SelectResult out;
    out.session = info->id();
    out.version = response.version();
    out.selected = response.selected();
    out.ms = watch.ms();
    return out;
  }

  absl::StatusOr<EditResult> Undo(const std::string& session) override {
    return UndoRedo(session, true);
  }
  absl::StatusOr<EditResult> Redo(const std::string& session) override {
    return UndoRedo(session, false);
  }

  // The points through a Watch snapshot (ids and every column, exactly as the server holds
  // them), in id order like the embedded backend's, so that renders and --out files match.
  // The wire API has no call that returns a selection's ids, so `selection` is empty.
  absl::StatusOr<FetchResult> Fetch(const std::string& session) override {
    const Stopwatch watch;
    absl::StatusOr<v1::SessionInfo> info = GetInfo(session);
    if (!info.ok()) return info.status();
    v1::WatchRequest request;
    request.set_session(info->id());
    request.set_from_version(0);
    request.set_id_order(true);
    grpc::ClientContext context;
    std::unique_ptr<grpc::ClientReader<v1::WatchEvent>> reader = stub_->Watch(&context, request);
    client::Replica replica;
    v1::WatchEvent event;
    absl::Status apply_status;
    while (!replica.ready() && reader->Read(&event)) {
      apply_status = replica.Apply(event);
      if (!apply_status.ok()) break;
    }
    const bool got = replica.ready();
    context.TryCancel();
    const grpc::Status final_status = reader->Finish();
    if (!apply_status.ok()) return apply_status;
    if (!got) {
      if (!final_status.ok()) return FromGrpc(final_status);
      return absl::DataLossError("the watch stream ended before its snapshot did");
    }
    FetchResult out;
    out.session = info->id();
    out.version = replica.version();
    out.points = replica.points();
    out.ms = watch.ms();
    return out;
  }

  // ClassifyOutliers over the wire; the scored points come from a snapshot of the same
  // version (Fetch), matched by id. Scores arrive quantised to 16 bits (1/65535 steps).
  absl::StatusOr<ClassifyResult> Classify(const std::string& session, const ToolRequest& request,
                                          bool with_points,
                                          const Interrupter* interrupter) override {
    const Stopwatch watch;
    absl::StatusOr<v1::SessionInfo> info = GetInfo(session);
    if (!info.ok()) return info.status();
    absl::StatusOr<client::SessionHandle> handle =
        client::SessionHandle::Open(channel_, info->id());
    if (!handle.ok()) return handle.status();
    handle->set_client(kCliClient);
    client::Scope scope;
    switch (request.scope.kind) {
      case ToolScope::Kind::kAll:
        scope = client::Scope::All();
        break;
      case ToolScope::Kind::kBrush:
        scope = client::Scope::InBrush(request.scope.brush);
        break;
      case ToolScope::Kind::kSelection:
        scope = client::Scope::Selected();
        break;
    }
    const client::SessionHandle::Params params(request.params.begin(), request.params.end());
    // The snapshot must be of the version the scores belong to: an edit by someone else in
    // between means classifying again (cheap when it did not touch the scope: cached).
    constexpr int kAttempts = 4;
    for (int attempt = 0; attempt < kAttempts; ++attempt) {
      if (WasCancelled(interrupter)) return absl::CancelledError("cancelled");
      absl::StatusOr<client::OutlierPreview> preview =
          handle->ClassifyOutliers(params, scope, /*with_combined=*/with_points);
      if (!preview.ok()) return preview.status();
      ClassifyResult out;
      out.session = info->id();
      out.version = preview->version;
      out.points = preview->ids.size();
      out.would_remove = preview->would_remove;
      out.cached = preview->cached;
      out.stats = preview->stats;
      if (!with_points) {
        out.ms = watch.ms();
        return out;
      }
      absl::StatusOr<FetchResult> fetched = Fetch(info->id());
      if (!fetched.ok()) return fetched.status();
      if (fetched->version != preview->version) continue;
      const PointSet& points = fetched->points;
      std::vector<Slot> slots(preview->ids.size());
      for (std::size_t i = 0; i < slots.size(); ++i) {
        slots[i] = points.SlotOf(preview->ids[i]);
        if (slots[i] == kNoSlot) {
          return absl::DataLossError(absl::StrCat("classify: point id ", preview->ids[i],
                                                  " is not in the snapshot of version ",
                                                  fetched->version));
        }
      }
      const auto dequantize = [](const std::vector<std::uint16_t>& q) {
        std::vector<float> v(q.size());
        for (std::size_t i = 0; i < q.size(); ++i) v[i] = DequantizeScore(q[i]);
        return v;
      };
      const std::vector<float> plane = dequantize(preview->plane);
      const std::vector<float> miniball = dequantize(preview->miniball);
      const std::vector<float> reciprocity = dequantize(preview->reciprocity);
      const std::vector<float> statistical = dequantize(preview->statistical);
      const std::vector<float> combined = dequantize(preview->combined);
      absl::StatusOr<PointSet> scored =
          ScoredPoints(points, slots, {plane, miniball, reciprocity, statistical, combined});
      if (!scored.ok()) return scored.status();
      out.scored = *std::move(scored);
      out.ms = watch.ms();
      return out;
    }
    return absl::AbortedError(absl::StrCat("classify: session '", session,
                                           "' kept changing while its points were fetched"));
  }

  absl::StatusOr<std::vector<ToolInfo>> Tools() override {
    v1::ListToolsRequest request;
    v1::ListToolsResponse response;
    grpc::ClientContext context;
    if (absl::Status s = FromGrpc(stub_->ListTools(&context, request, &response)); !s.ok())
      return s;
    std::vector<ToolInfo> out;
    for (const v1::ToolDescription& t : response.tools()) {
      ToolInfo info;
      info.name = t.name();
      info.summary = t.summary();
      for (const v1::ToolParam& p : t.params()) info.params.push_back(wire::FromProto(p));
      out.push_back(std::move(info));
    }
    return out;
  }

 private:
  absl::StatusOr<v1::SessionInfo> GetInfo(const std::string& session) {
    v1::GetSessionRequest request;
    request.set_session(session);
    v1::SessionInfo info;
    grpc::ClientContext context;
    if (absl::Status s = FromGrpc(stub_->GetSession(&context, request, &info)); !s.ok()) return s;
    return info;
  }

  // The size of the command line's selection. The wire API reports it only as the answer of a
  // Select call, so this subtracts a brush that lies outside the session's bounds: the
  // selection keeps its members and the answer is its size.
  absl::StatusOr<std::size_t> SelectionSize(const v1::SessionInfo& info) {
    Eigen::Vector3d far(0.0, 0.0, 0.0);
    double extent = 1.0;
    if (info.has_bounds()) {
      const Eigen::Vector3d lo = FromVec(info.bounds().min());
      const Eigen::Vector3d hi = FromVec(info.bounds().max());
      extent = std::max(1.0, (hi - lo).norm() + hi.cwiseAbs().maxCoeff());
      far = hi + Eigen::Vector3d::Constant(4.0 * extent);
    }
    Brush brush;
    brush.shape = BrushShape::kBox;
    brush.center = far;
    brush.half_extents = Eigen::Vector3d::Constant(extent);
    v1::SelectRequest request;
    request.set_session(info.id());
    request.set_client(kCliClient);
    request.set_op(v1::SELECT_OP_SUBTRACT);
    wire::ToProto(brush, request.mutable_brush());
    v1::SelectResponse response;
    grpc::ClientContext context;
    if (absl::Status s = FromGrpc(stub_->Select(&context, request, &response)); !s.ok()) return s;
    return static_cast<std::size_t>(response.selected());
  }

  absl::StatusOr<EditResult> UndoRedo(const std::string& session, bool undo) {
    const Stopwatch watch;
    absl::StatusOr<v1::SessionInfo> info = GetInfo(session);
    if (!info.ok()) return info.status();
    v1::UndoRequest request;
    request.set_session(info->id());
    request.set_client(kCliClient);
    v1::ToolResponse response;
    grpc::ClientContext context;
    const grpc::Status status = undo ? stub_->Undo(&context, request, &response)
                                     : stub_->Redo(&context, request, &response);
    if (absl::Status s = FromGrpc(status); !s.ok()) return s;
    return ToEditResult(info->id(), undo ? "undo" : "redo", response, watch.ms());
  }

  std::string target_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::ScanClean::Stub> stub_;
};

}  // namespace

void WaitForStartingServer(grpc::Channel& channel) {
  channel.WaitForConnected(std::chrono::system_clock::now() + std::chrono::seconds(3));
}

client::ConnectOptions ToConnectOptions(const RemoteOptions& options) {
  client::ConnectOptions out;
  out.token = options.token;
  out.tls_ca_file = options.tls_ca;
  out.tls_cert_file = options.tls_cert;
  out.tls_key_file = options.tls_key;
  out.tls_server_name = options.tls_server_name;
  return client::FromEnvironment(std::move(out));
}

absl::StatusOr<std::unique_ptr<RemoteBackend>> OpenRemoteBackend(const std::string& target,
                                                                 const RemoteOptions& options) {
  absl::StatusOr<std::shared_ptr<grpc::Channel>> channel =
      client::Connect(target, ToConnectOptions(options));
  if (!channel.ok()) return channel.status();
  return std::make_unique<RemoteBackendImpl>(target, *std::move(channel));
}

}  // namespace scanclean::cli
