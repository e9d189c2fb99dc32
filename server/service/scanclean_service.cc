#include "server/service/scanclean_service.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <thread>
#include <utility>

#include "absl/strings/str_cat.h"
#include "proto/wire/wire_codec.h"
#include "server/core/sample_scan.h"
#include "server/core/status_util.h"
#include "server/service/service_core.h"
#include "server/session/outlier_cache.h"

namespace scanclean::service {

namespace {

using Clock = std::chrono::steady_clock;

double MillisecondsSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

int DefaultThreads(int requested) {
  if (requested > 0) return requested;
  const unsigned hw = std::thread::hardware_concurrency();
  return static_cast<int>(std::max(2u, hw));
}

grpc::Status InvalidArgument(std::string_view field, std::string_view what) {
  return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                      CapMessage(absl::StrCat(AbslView(field), ": ", AbslView(what))));
}

std::string NewSessionName(std::string_view hint) {
  static std::atomic<std::uint64_t> counter{0};
  std::string base(hint.empty() ? "scan" : hint);
  if (base.size() > 200) base.resize(200);
  const auto now = std::chrono::system_clock::now().time_since_epoch();
  return absl::StrCat(base, "-", std::chrono::duration_cast<std::chrono::milliseconds>(now).count(),
                      "-", counter.fetch_add(1));
}

// File name without directories and extension.
std::string Stem(std::string_view file_name) {
  const std::size_t slash = file_name.find_last_of("/\\");
  if (slash != std::string_view::npos) file_name.remove_prefix(slash + 1);
  const std::size_t dot = file_name.rfind('.');
  if (dot != std::string_view::npos && dot > 0) file_name = file_name.substr(0, dot);
  return std::string(file_name);
}

// A unary reactor whose work runs on a worker thread and can be cancelled by the client.
class CancellableUnary : public grpc::ServerUnaryReactor {
 public:
  explicit CancellableUnary(Interrupter::ProgressSink sink = {})
      : interrupter(std::make_shared<Interrupter>(std::move(sink))) {}
  const std::shared_ptr<Interrupter> interrupter;
  void OnCancel() override { interrupter->Cancel(); }
  void OnDone() override { delete this; }
};

// Runs `fn(interrupter)` -> grpc::Status on `post`'s executor and finishes the call with it.
template <typename Post, typename Fn>
grpc::ServerUnaryReactor* RunUnary(ServiceCore* core, Post post, Fn fn,
                                   Interrupter::ProgressSink sink = {}) {
  auto* reactor = new CancellableUnary(std::move(sink));
  if (grpc::Status s = core->CheckAccepting(); !s.ok()) {
    reactor->Finish(s);
    return reactor;
  }
  post([reactor, fn = std::move(fn)]() mutable {
    grpc::Status status = fn(reactor->interrupter.get());
    reactor->Finish(status);
  });
  return reactor;
}

grpc::ServerUnaryReactor* FinishNow(grpc::CallbackServerContext* context, grpc::Status status) {
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  reactor->Finish(status);
  return reactor;
}

}  // namespace

// --- ServiceCore ---------------------------------------------------------------------------

ServiceCore::ServiceCore(SessionManager* m, const ServiceOptions& o)
    : manager(m),
      options(o),
      edit_pool("edit", DefaultThreads(o.edit_threads)),
      io_pool("io", std::max(1, o.io_threads)),
      strands(&edit_pool) {}

void ServiceCore::AddQueuedBytes(std::size_t bytes) {
  const std::size_t now = watch_queued_bytes.fetch_add(bytes) + bytes;
  std::size_t peak = watch_queued_peak_bytes.load();
  while (now > peak && !watch_queued_peak_bytes.compare_exchange_weak(peak, now)) {
  }
}

void ServiceCore::SubQueuedBytes(std::size_t bytes) { watch_queued_bytes.fetch_sub(bytes); }

grpc::Status ServiceCore::CheckAccepting() const {
  if (shutting_down.load()) {
    return grpc::Status(grpc::StatusCode::UNAVAILABLE, "the server is shutting down");
  }
  return grpc::Status::OK;
}

absl::StatusOr<std::shared_ptr<Session>> ServiceCore::FindSession(std::string_view id_or_name,
                                                                  std::string_view field) const {
  if (id_or_name.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(AbslView(field), ": required"));
  }
  return manager->Get(id_or_name);
}

void FillSessionInfo(const SessionSummary& s, v1::SessionInfo* info) {
  info->set_id(s.id);
  info->set_name(s.name);
  info->set_version(s.version);
  info->set_point_count(s.points);
  if (!s.world_bounds.isEmpty()) {
    v1::Bounds* b = info->mutable_bounds();
    b->mutable_min()->set_x(s.world_bounds.min().x());
    b->mutable_min()->set_y(s.world_bounds.min().y());
    b->mutable_min()->set_z(s.world_bounds.min().z());
    b->mutable_max()->set_x(s.world_bounds.max().x());
    b->mutable_max()->set_y(s.world_bounds.max().y());
    b->mutable_max()->set_z(s.world_bounds.max().z());
  }
  v1::Schema* schema = info->mutable_schema();
  schema->set_has_normals(s.has_normals);
  schema->set_has_colors(s.has_colors);
  schema->set_has_radii(s.has_radii);
  for (const AttributeSpec& a : s.attributes) {
    v1::Attribute* attr = schema->add_attributes();
    attr->set_name(a.name);
    attr->set_type(wire::ToProto(a.type));
  }
  info->set_undo_depth(static_cast<std::uint32_t>(s.undo_depth));
  info->set_redo_depth(static_cast<std::uint32_t>(s.redo_depth));
}

void FillSessionInfo(const Session& session, v1::SessionInfo* info) {
  FillSessionInfo(session.Summary(), info);
  session.Read("", [info](const SessionView& view) {
    v1::Vec3* origin = info->mutable_schema()->mutable_origin();
    origin->set_x(view.points.origin().x());
    origin->set_y(view.points.origin().y());
    origin->set_z(view.points.origin().z());
  });
}

absl::StatusOr<ToolRequest> ToToolRequest(const v1::ToolRequest& request) {
  if (request.tool().empty()) return absl::InvalidArgumentError("tool: required");
  ToolParams params(request.params().begin(), request.params().end());
  if (request.has_scope() && (params.contains("scope") || params.contains("brush"))) {
    return absl::InvalidArgumentError(
        "scope: given both as the scope field and as a scope/brush parameter");
  }
  absl::StatusOr<ToolRequest> tool = MakeToolRequest(request.tool(), std::move(params));
  if (!tool.ok()) return tool.status();
  if (request.has_scope()) {
    const v1::Scope& scope = request.scope();
    switch (scope.kind_case()) {
      case v1::Scope::kAll:
        tool->scope.kind = ToolScope::Kind::kAll;
        break;
      case v1::Scope::kSelection:
        tool->scope.kind = ToolScope::Kind::kSelection;
        break;
      case v1::Scope::kBrush: {
        absl::StatusOr<Brush> brush = wire::FromProto(scope.brush(), "scope.brush");
        if (!brush.ok()) return brush.status();
        tool->scope.kind = ToolScope::Kind::kBrush;
        tool->scope.brush = *brush;
        break;
      }
      case v1::Scope::KIND_NOT_SET:
        break;
    }
  }
  return tool;
}

std::string ClientName(std::string_view requested, const grpc::CallbackServerContext* context) {
  if (!requested.empty()) return std::string(requested);
  return context->peer();
}

void CountOutlierRun(ServiceCore* core, std::string_view tool, bool cached) {
  if (tool != "outliers") return;
  (cached ? core->outlier_scores_reused : core->outlier_classifications).fetch_add(1);
}

void FillToolResponse(const ApplyResult& result, std::uint64_t request_id,
                      v1::ToolResponse* response) {
  response->set_request_id(request_id);
  response->set_version(result.version);
  response->set_removed(result.removed);
  response->set_changed(result.changed);
  response->set_added(result.added);
  response->set_point_count(result.points);
  response->set_milliseconds(result.milliseconds);
  response->mutable_stats()->insert(result.stats.begin(), result.stats.end());
}

namespace {

// Thinning state of one request's progress (see MakeProgressSink).
struct ProgressThrottle {
  ServiceCore* core = nullptr;
  std::string session_id;
  std::uint64_t request_id = 0;
  std::string tool;
  std::chrono::steady_clock::duration min_interval{};
  double min_step = 0.0;

  std::mutex mu;  // only ever try-locked
  std::string stage;
  double fraction = -1.0;  // last published fraction of `stage`
  std::chrono::steady_clock::time_point published{};

  void Report(std::string_view report_stage, double report_fraction) {
    if (!(report_fraction >= 0.0)) report_fraction = 0.0;  // also NaN
    report_fraction = std::min(report_fraction, 1.0);
    std::unique_lock<std::mutex> lock(mu, std::try_to_lock);
    if (!lock.owns_lock()) return;  // another report is being published: drop this one
    const auto now = std::chrono::steady_clock::now();
    const bool new_stage = report_stage != stage;
    if (!new_stage) {
      if (report_fraction <= fraction) return;  // late or repeated report
      const bool done = report_fraction >= 1.0;
      if (!done && report_fraction - fraction < min_step && now - published < min_interval) {
        return;
      }
    } else {
      stage.assign(report_stage.data(), report_stage.size());
    }
    fraction = report_fraction;
    published = now;
    v1::ProgressEvent event;
    event.set_request_id(request_id);
    event.set_tool(tool);
    event.set_stage(stage);
    event.set_fraction(report_fraction);
    core->progress_events.fetch_add(1, std::memory_order_relaxed);
    PublishProgress(core, session_id, event);
  }
};

}  // namespace

Interrupter::ProgressSink MakeProgressSink(ServiceCore* core, std::string session_id,
                                           std::uint64_t request_id, std::string tool) {
  auto throttle = std::make_shared<ProgressThrottle>();
  throttle->core = core;
  throttle->session_id = std::move(session_id);
  throttle->request_id = request_id;
  throttle->tool = std::move(tool);
  throttle->min_interval = std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double, std::milli>(
          std::max(0.0, core->options.progress_min_interval_ms)));
  throttle->min_step = std::max(0.0, core->options.progress_min_step);
  return [throttle](std::string_view stage, double fraction) { throttle->Report(stage, fraction); };
}

absl::StatusOr<ApplyResult> RunToolRequest(Session* session, const ToolRequest& request,
                                           std::string_view client, const Interrupter* interrupter,
                                           std::chrono::system_clock::time_point deadline,
                                           bool* cached_scores) {
  if (cached_scores != nullptr) *cached_scores = false;
  const auto past_deadline = [&] { return std::chrono::system_clock::now() > deadline; };
  if (past_deadline()) {
    return absl::DeadlineExceededError(
        absl::StrCat("tool '", request.tool, "': the deadline passed before it started"));
  }
  if (WasCancelled(interrupter)) {
    return absl::CancelledError(absl::StrCat("tool '", request.tool, "': cancelled"));
  }
  bool cached = false;
  absl::StatusOr<ApplyResult> result = session->ApplyTool(
      request.tool, client, [&](const SessionView& view) -> absl::StatusOr<Edit> {
        return RunToolWithOutlierCache(request, view, session->outlier_cache(), client, interrupter,
                                       &cached);
      });
  if (result.ok() && cached_scores != nullptr) *cached_scores = cached;
  if (!result.ok() && result.status().code() == absl::StatusCode::kCancelled && past_deadline()) {
    return absl::DeadlineExceededError(
        absl::StrCat("tool '", request.tool, "': the deadline passed while it ran"));
  }
  return result;
}

// --- Upload --------------------------------------------------------------------------------

namespace {

class UploadReactor : public grpc::ServerReadReactor<v1::UploadRequest> {
 public:
  UploadReactor(ServiceCore* core, grpc::CallbackServerContext* context,
                v1::UploadResponse* response)
      : core_(core), context_(context), response_(response), start_(Clock::now()) {
    if (grpc::Status s = core_->CheckAccepting(); !s.ok()) {
      FinishOnce(s);
      return;
    }
    StartRead(&request_);
  }

  void OnReadDone(bool ok) override {
    if (!ok) {
      if (context_->IsCancelled()) {
        FinishOnce(grpc::Status(grpc::StatusCode::CANCELLED, "upload cancelled"));
        return;
      }
      if (!have_header_) {
        FinishOnce(InvalidArgument("header", "the stream ended before the header message"));
        return;
      }
      if (header_.total_bytes() != 0 && bytes_.size() != header_.total_bytes()) {
        FinishOnce(InvalidArgument(
            "header.total_bytes",
            absl::StrCat("announced ", header_.total_bytes(), " bytes, received ", bytes_.size())));
        return;
      }
      core_->edit_pool.Post([this] { Parse(); });
      return;
    }
    if (!have_header_) {
      if (request_.part_case() != v1::UploadRequest::kHeader) {
        FinishOnce(InvalidArgument("header", "the first message must carry the header"));
        return;
      }
      header_ = request_.header();
      have_header_ = true;
      if (header_.total_bytes() > core_->options.max_upload_bytes) {
        FinishOnce(grpc::Status(
            grpc::StatusCode::RESOURCE_EXHAUSTED,
            absl::StrCat("header.total_bytes: ", header_.total_bytes(),
                         " bytes exceed the upload limit of ", core_->options.max_upload_bytes)));
        return;
      }
      if (header_.name().size() > 256) {
        FinishOnce(InvalidArgument("header.name", "longer than 256 characters"));
        return;
      }
      absl::StatusOr<PointFormat> format = wire::FromProto(header_.format(), "header.format");
      if (!format.ok()) {
        FinishOnce(ToGrpcStatus(format.status()));
        return;
      }
      format_ = *format;
      if (format_ == PointFormat::kUnknown &&
          FormatFromPath(header_.file_name()) == PointFormat::kUnknown) {
        FinishOnce(InvalidArgument("header.format",
                                   "unspecified and the file name has no known extension"));
        return;
      }
      bytes_.reserve(std::min<std::uint64_t>(header_.total_bytes(), 64u << 20));
    } else {
      if (request_.part_case() != v1::UploadRequest::kData) {
        FinishOnce(InvalidArgument("data", "only the first message may carry a header"));
        return;
      }
      if (bytes_.size() + request_.data().size() > core_->options.max_upload_bytes) {
        FinishOnce(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                                absl::StrCat("upload exceeds the limit of ",
                                             core_->options.max_upload_bytes, " bytes")));
        return;
      }
      bytes_.append(request_.data());
    }
    StartRead(&request_);
  }

  void OnCancel() override { interrupter_.Cancel(); }
  void OnDone() override { delete this; }

 private:
  void Parse() {
    ReadOptions options;
    options.limits = core_->options.read_limits;
    options.limits.max_bytes =
        std::min<std::uint64_t>(options.limits.max_bytes, core_->options.max_upload_bytes);
    options.format = format_;
    options.drop_invalid_points = true;
    ReadReport report;
    const std::string file_name = header_.file_name().empty() ? "upload" : header_.file_name();
    absl::StatusOr<PointSet> points =
        ReadPointBuffer(std::span<const std::uint8_t>(
                            reinterpret_cast<const std::uint8_t*>(bytes_.data()), bytes_.size()),
                        file_name, options, &report, &interrupter_);
    const std::size_t received = bytes_.size();
    std::string().swap(bytes_);
    if (!points.ok()) {
      spdlog::info("upload {}: {}", file_name, std::string(points.status().message()));
      FinishOnce(ToGrpcStatus(points.status()));
      return;
    }
    if (interrupter_.cancelled()) {
      FinishOnce(grpc::Status(grpc::StatusCode::CANCELLED, "upload cancelled"));
      return;
    }
    const std::string name =
        header_.name().empty() ? NewSessionName(Stem(file_name)) : header_.name();
    const std::size_t count = points->size();
    absl::StatusOr<std::shared_ptr<Session>> session =
        core_->manager->Create(name, std::move(*points));
    if (!session.ok()) {
      FinishOnce(ToGrpcStatus(session.status()));
      return;
    }
    FillSessionInfo(**session, response_->mutable_session());
    response_->set_dropped_invalid(report.dropped_invalid);
    response_->set_milliseconds(MillisecondsSince(start_));
    spdlog::info("session {} tool upload: {} points from {} ({} bytes) in {:.1f} ms",
                 (*session)->id(), count, file_name, received, response_->milliseconds());
    FinishOnce(grpc::Status::OK);
  }

  void FinishOnce(const grpc::Status& status) {
    if (finished_) return;
    finished_ = true;
    Finish(status);
  }

  ServiceCore* core_;
  grpc::CallbackServerContext* context_;
  v1::UploadResponse* response_;
  Clock::time_point start_;
  v1::UploadRequest request_;
  v1::UploadRequest::Header header_;
  bool have_header_ = false;
  PointFormat format_ = PointFormat::kUnknown;
  std::string bytes_;
  Interrupter interrupter_;
  bool finished_ = false;  // reads and the parse are sequential, so no lock is needed
};

// --- Download ------------------------------------------------------------------------------

class DownloadReactor : public grpc::ServerWriteReactor<v1::DownloadChunk> {
 public:
  DownloadReactor(ServiceCore* core, const v1::DownloadRequest& request)
      : core_(core), request_(request) {
    if (grpc::Status s = core_->CheckAccepting(); !s.ok()) {
      Finish(s);
      return;
    }
    core_->edit_pool.Post([this] { Prepare(); });
  }

  void OnWriteDone(bool ok) override {
    if (!ok) {
      Finish(grpc::Status(grpc::StatusCode::CANCELLED, "the client stopped reading"));
      return;
    }
    Next();
  }
  void OnCancel() override { interrupter_.Cancel(); }
  void OnDone() override { delete this; }

 private:
  void Prepare() {
    const Clock::time_point start = Clock::now();
    absl::StatusOr<std::shared_ptr<Session>> session =
        core_->FindSession(request_.session(), "session");
    if (!session.ok()) {
      Finish(ToGrpcStatus(session.status()));
      return;
    }
    absl::StatusOr<PointFormat> format = wire::FromProto(request_.format(), "format");
    if (!format.ok()) {
      Finish(ToGrpcStatus(format.status()));
      return;
    }
    if (*format == PointFormat::kUnknown) {
      Finish(InvalidArgument("format", "required"));
      return;
    }
    WriteOptions options;
    options.format = *format;
    options.binary = !request_.ascii();
    absl::StatusOr<std::string> data = absl::InternalError("not written");
    std::size_t points = 0;
    // Encode a snapshot: it holds the points in ascending id order (the file order of an
    // import; the session itself stores them in spatial order), and edits are not held up
    // while a large or text file is written.
    {
      PointSet copy = (*session)->Snapshot().first;
      points = copy.size();
      data = WritePointBuffer(copy, *format, options, &interrupter_);
    }
    if (!data.ok()) {
      Finish(ToGrpcStatus(data.status()));
      return;
    }
    data_ = std::move(*data);
    spdlog::info("session {} tool download: {} points as {} ({} bytes) in {:.1f} ms",
                 (*session)->id(), points, FormatName(*format), data_.size(),
                 MillisecondsSince(start));
    Next();
  }

  void Next() {
    if (interrupter_.cancelled()) {
      Finish(grpc::Status(grpc::StatusCode::CANCELLED, "download cancelled"));
      return;
    }
    if (offset_ >= data_.size() && offset_ > 0) {
      Finish(grpc::Status::OK);
      return;
    }
    const std::size_t n = std::min(core_->options.download_chunk_bytes, data_.size() - offset_);
    chunk_.Clear();
    if (offset_ == 0) chunk_.set_total_bytes(data_.size());
    chunk_.set_data(data_.substr(offset_, n));
    offset_ += n;
    if (data_.empty()) offset_ = 1;  // one empty chunk, then done
    StartWrite(&chunk_);
  }

  ServiceCore* core_;
  v1::DownloadRequest request_;
  std::string data_;
  std::size_t offset_ = 0;
  v1::DownloadChunk chunk_;
  Interrupter interrupter_;
};

}  // namespace

// --- ScanCleanService ----------------------------------------------------------------------

ScanCleanService::ScanCleanService(SessionManager* manager, const ServiceOptions& options)
    : core_(std::make_unique<ServiceCore>(manager, options)) {}

ScanCleanService::~ScanCleanService() { Stop(); }

void ScanCleanService::BeginShutdown() {
  if (core_->shutting_down.exchange(true)) return;
  spdlog::info("service: shutting down");
  FinishAllWatchers(core_.get(),
                    grpc::Status(grpc::StatusCode::UNAVAILABLE, "the server is shutting down"));
}

void ScanCleanService::Stop() {
  core_->edit_pool.Stop();
  core_->io_pool.Stop();
}

ServiceStats ScanCleanService::stats() const {
  ServiceStats s;
  {
    std::lock_guard<std::mutex> lock(core_->watchers_mu);
    for (const auto& w : core_->watchers) s.watchers += w.expired() ? 0 : 1;
  }
  s.watch_queued_bytes = core_->watch_queued_bytes.load();
  s.watch_queued_peak_bytes = core_->watch_queued_peak_bytes.load();
  s.resyncs = core_->resyncs.load();
  s.edits = core_->edits.load();
  s.progress_events = core_->progress_events.load();
  s.outlier_classifications = core_->outlier_classifications.load();
  s.outlier_scores_reused = core_->outlier_scores_reused.load();
  return s;
}

grpc::ServerUnaryReactor* ScanCleanService::CreateSession(grpc::CallbackServerContext* context,
                                                          const v1::CreateSessionRequest* request,
                                                          v1::SessionInfo* response) {
  ServiceCore* core = core_.get();
  return RunUnary(
      core, [core](auto task) { core->edit_pool.Post(std::move(task)); },
      [core, request, response](const Interrupter*) -> grpc::Status {
        if (request->name().size() > 256) {
          return InvalidArgument("name", "longer than 256 characters");
        }
        PointSet points;
        std::string what = "empty";
        if (request->has_sample()) {
          const v1::SampleScan& sample = request->sample();
          SampleScanOptions o;
          switch (sample.shape()) {
            case v1::SampleScan::SHAPE_UNSPECIFIED:
            case v1::SampleScan::SHAPE_SPHERE:
              o.shape = SampleShape::kSphere;
              break;
            case v1::SampleScan::SHAPE_TORUS:
              o.shape = SampleShape::kTorus;
              break;
            case v1::SampleScan::SHAPE_HEIGHT_FIELD:
              o.shape = SampleShape::kHeightField;
              break;
            case v1::SampleScan::SHAPE_BLOCK:
              o.shape = SampleShape::kBlock;
              break;
            default:
              return InvalidArgument("sample.shape", "unknown shape");
          }
          if (sample.points() == 0) return InvalidArgument("sample.points", "must be > 0");
          if (sample.points() > core->options.read_limits.max_points) {
            return grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                                absl::StrCat("sample.points: more than the limit of ",
                                             core->options.read_limits.max_points));
          }
          o.points = sample.points();
          if (sample.size() != 0) o.size = sample.size();
          o.noise = sample.noise();
          o.uniform_outliers = sample.uniform_outliers();
          if (sample.seed() != 0) o.seed = sample.seed();
          absl::StatusOr<PointSet> made = MakeSampleScan(o);
          if (!made.ok()) {
            return ToGrpcStatus(
                absl::InvalidArgumentError(absl::StrCat("sample: ", made.status().message())));
          }
          points = std::move(*made);
          what = absl::StrCat(points.size(), " generated points");
        }
        const std::string name = request->name().empty() ? NewSessionName("scan") : request->name();
        absl::StatusOr<std::shared_ptr<Session>> session =
            core->manager->Create(name, std::move(points));
        if (!session.ok()) return ToGrpcStatus(session.status());
        FillSessionInfo(**session, response);
        spdlog::info("session {} tool create: '{}', {}", (*session)->id(), name, what);
        return grpc::Status::OK;
      });
}

grpc::ServerUnaryReactor* ScanCleanService::ListSessions(grpc::CallbackServerContext* context,
                                                         const v1::ListSessionsRequest*,
                                                         v1::ListSessionsResponse* response) {
  if (grpc::Status s = core_->CheckAccepting(); !s.ok()) return FinishNow(context, s);
  for (const SessionSummary& summary : core_->manager->List()) {
    FillSessionInfo(summary, response->add_sessions());
  }
  return FinishNow(context, grpc::Status::OK);
}

grpc::ServerUnaryReactor* ScanCleanService::GetSession(grpc::CallbackServerContext* context,
                                                       const v1::GetSessionRequest* request,
                                                       v1::SessionInfo* response) {
  ServiceCore* core = core_.get();
  return RunUnary(
      core, [core](auto task) { core->edit_pool.Post(std::move(task)); },
      [core, request, response](const Interrupter*) -> grpc::Status {
        absl::StatusOr<std::shared_ptr<Session>> session =
            core->FindSession(request->session(), "session");
        if (!session.ok()) return ToGrpcStatus(session.status());
        FillSessionInfo(**session, response);
        return grpc::Status::OK;
      });
}

grpc::ServerUnaryReactor* ScanCleanService::DeleteSession(grpc::CallbackServerContext* context,
                                                          const v1::DeleteSessionRequest* request,
                                                          v1::DeleteSessionResponse*) {
  ServiceCore* core = core_.get();
  return RunUnary(
      core, [core](auto task) { core->edit_pool.Post(std::move(task)); },
      [core, request](const Interrupter*) -> grpc::Status {
        if (request->session().empty()) return InvalidArgument("session", "required");
        std::string id;
        if (auto session = core->manager->Get(request->session()); session.ok()) {
          id = (*session)->id();
        }
        if (absl::Status s = core->manager->Delete(request->session()); !s.ok()) {
          return ToGrpcStatus(s);
        }
        if (!id.empty()) core->strands.Forget(id);
        spdlog::info("session {} tool delete", id.empty() ? request->session() : id);
        return grpc::Status::OK;
      });
}

grpc::ServerReadReactor<v1::UploadRequest>* ScanCleanService::Upload(
    grpc::CallbackServerContext* context, v1::UploadResponse* response) {
  return new UploadReactor(core_.get(), context, response);
}

grpc::ServerWriteReactor<v1::DownloadChunk>* ScanCleanService::Download(
    grpc::CallbackServerContext* context, const v1::DownloadRequest* request) {
  return new DownloadReactor(core_.get(), *request);
}

grpc::ServerBidiReactor<v1::ToolRequest, v1::ToolResponse>* ScanCleanService::Edit(
    grpc::CallbackServerContext* context) {
  return NewEditReactor(core_.get(), context);
}

grpc::ServerUnaryReactor* ScanCleanService::Apply(grpc::CallbackServerContext* context,
                                                  const v1::ToolRequest* request,
                                                  v1::ToolResponse* response) {
  ServiceCore* core = core_.get();
  absl::StatusOr<std::shared_ptr<Session>> session =
      core->FindSession(request->session(), "session");
  if (!session.ok()) return FinishNow(context, ToGrpcStatus(session.status()));
  absl::StatusOr<ToolRequest> tool = ToToolRequest(*request);
  if (!tool.ok()) return FinishNow(context, ToGrpcStatus(tool.status()));
  std::shared_ptr<Strand> strand = core->strands.Get((*session)->id());
  const std::string client = ClientName(request->client(), context);
  const auto deadline = context->deadline();
  return RunUnary(
      core, [strand](auto task) { strand->Post(std::move(task)); },
      [core, session = *session, tool = std::move(*tool), client, deadline, request,
       response](const Interrupter* interrupter) -> grpc::Status {
        bool cached = false;
        absl::StatusOr<ApplyResult> result =
            RunToolRequest(session.get(), tool, client, interrupter, deadline, &cached);
        if (!result.ok()) {
          spdlog::info("session {} tool {} client {}: {}", session->id(), tool.tool, client,
                       std::string(result.status().message()));
          return ToGrpcStatus(result.status());
        }
        core->edits.fetch_add(1);
        CountOutlierRun(core, tool.tool, cached);
        FillToolResponse(*result, request->request_id(), response);
        response->set_cached(cached);
        spdlog::info("session {} tool {} client {}: version {} -{} ~{} +{} in {:.1f} ms",
                     session->id(), tool.tool, client, result->version, result->removed,
                     result->changed, result->added, result->milliseconds);
        return grpc::Status::OK;
      },
      MakeProgressSink(core, (*session)->id(), request->request_id(), request->tool()));
}

grpc::ServerUnaryReactor* ScanCleanService::ListTools(grpc::CallbackServerContext* context,
                                                      const v1::ListToolsRequest*,
                                                      v1::ListToolsResponse* response) {
  for (const ToolInfo& info : scanclean::ListTools()) {
    v1::ToolDescription* tool = response->add_tools();
    tool->set_name(info.name);
    tool->set_summary(info.summary);
    for (const ParamInfo& p : info.params) {
      v1::ToolParam* param = tool->add_params();
      param->set_name(p.name);
      param->set_default_value(p.default_value);
      param->set_help(p.help);
    }
  }
  return FinishNow(context, grpc::Status::OK);
}

namespace {

grpc::ServerUnaryReactor* UndoRedo(ServiceCore* core, grpc::CallbackServerContext* context,
                                   const v1::UndoRequest* request, v1::ToolResponse* response,
                                   bool redo) {
  absl::StatusOr<std::shared_ptr<Session>> session =
      core->FindSession(request->session(), "session");
  if (!session.ok()) return FinishNow(context, ToGrpcStatus(session.status()));
  std::shared_ptr<Strand> strand = core->strands.Get((*session)->id());
  const std::string client = ClientName(request->client(), context);
  return RunUnary(
      core, [strand](auto task) { strand->Post(std::move(task)); },
      [core, session = *session, client, response, redo](const Interrupter*) -> grpc::Status {
        const char* what = redo ? "redo" : "undo";
        absl::StatusOr<ApplyResult> result = redo ? session->Redo(client) : session->Undo(client);
        if (!result.ok()) {
          spdlog::info("session {} tool {} client {}: {}", session->id(), what, client,
                       std::string(result.status().message()));
          return ToGrpcStatus(result.status());
        }
        core->edits.fetch_add(1);
        FillToolResponse(*result, 0, response);
        spdlog::info("session {} tool {} client {}: version {} -{} ~{} +{} in {:.1f} ms",
                     session->id(), what, client, result->version, result->removed, result->changed,
                     result->added, result->milliseconds);
        return grpc::Status::OK;
      });
}

}  // namespace

grpc::ServerUnaryReactor* ScanCleanService::Undo(grpc::CallbackServerContext* context,
                                                 const v1::UndoRequest* request,
                                                 v1::ToolResponse* response) {
  return UndoRedo(core_.get(), context, request, response, /*redo=*/false);
}

grpc::ServerUnaryReactor* ScanCleanService::Redo(grpc::CallbackServerContext* context,
                                                 const v1::UndoRequest* request,
                                                 v1::ToolResponse* response) {
  return UndoRedo(core_.get(), context, request, response, /*redo=*/true);
}

grpc::ServerUnaryReactor* ScanCleanService::Select(grpc::CallbackServerContext* context,
                                                   const v1::SelectRequest* request,
                                                   v1::SelectResponse* response) {
  ServiceCore* core = core_.get();
  absl::StatusOr<std::shared_ptr<Session>> session =
      core->FindSession(request->session(), "session");
  if (!session.ok()) return FinishNow(context, ToGrpcStatus(session.status()));
  std::optional<Brush> brush;
  switch (request->op()) {
    case v1::SELECT_OP_ADD:
    case v1::SELECT_OP_SUBTRACT: {
      if (!request->has_brush())
        return FinishNow(context, InvalidArgument("brush", "required for ADD and SUBTRACT"));
      absl::StatusOr<Brush> b = wire::FromProto(request->brush(), "brush");
      if (!b.ok()) return FinishNow(context, ToGrpcStatus(b.status()));
      brush = *b;
      break;
    }
    case v1::SELECT_OP_CLEAR:
    case v1::SELECT_OP_INVERT:
      break;
    default:
      return FinishNow(context, InvalidArgument("op", "required (ADD, SUBTRACT, CLEAR or INVERT)"));
  }
  std::shared_ptr<Strand> strand = core->strands.Get((*session)->id());
  const std::string client = ClientName(request->client(), context);
  const v1::SelectOp op = request->op();
  return RunUnary(
      core, [strand](auto task) { strand->Post(std::move(task)); },
      [session = *session, client, brush, op, response](const Interrupter*) -> grpc::Status {
        std::size_t selected = 0;
        switch (op) {
          case v1::SELECT_OP_ADD:
          case v1::SELECT_OP_SUBTRACT: {
            absl::StatusOr<std::size_t> n = session->SelectBrush(
                client, *brush, op == v1::SELECT_OP_ADD ? SelectOp::kAdd : SelectOp::kSubtract);
            if (!n.ok()) return ToGrpcStatus(n.status());
            selected = *n;
            break;
          }
          case v1::SELECT_OP_CLEAR:
            session->ClearSelection(client);
            break;
          default:
            selected = session->InvertSelection(client);
            break;
        }
        response->set_selected(selected);
        spdlog::debug("session {} tool select client {}: {} selected", session->id(), client,
                      selected);
        return grpc::Status::OK;
      });
}

grpc::ServerWriteReactor<v1::WatchEvent>* ScanCleanService::Watch(
    grpc::CallbackServerContext* context, const v1::WatchRequest* request) {
  return NewWatchReactor(core_.get(), context, request);
}

grpc::ServerWriteReactor<v1::ClassifyOutliersChunk>* ScanCleanService::ClassifyOutliers(
    grpc::CallbackServerContext* context, const v1::ClassifyOutliersRequest* request) {
  return NewClassifyReactor(core_.get(), context, request);
}

}  // namespace scanclean::service
