// Upload: a header, then the file's bytes in chunks; parsed on a worker into a new session.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <span>
#include <string>
#include <utility>

#include "absl/strings/str_cat.h"
#include "proto/wire/wire_codec.h"
#include "server/core/log_text.h"
#include "server/service/calls.h"
#include "server/service/convert.h"
#include "server/service/status_map.h"

namespace scanclean::service {
namespace {

using Clock = std::chrono::steady_clock;

// File name without directories and extension, control characters replaced by '_' (session
// names may not hold them).
std::string Stem(std::string_view file_name) {
  const std::size_t slash = file_name.find_last_of("/\\");
  if (slash != std::string_view::npos) file_name.remove_prefix(slash + 1);
  const std::size_t dot = file_name.rfind('.');
  if (dot != std::string_view::npos && dot > 0) file_name = file_name.substr(0, dot);
  std::string stem(file_name);
  for (char& c : stem) {
    if (HasControlCharacters(std::string_view(&c, 1))) c = '_';
  }
  return stem;
}

class UploadReactor : public grpc::ServerReadReactor<v1::UploadRequest> {
 public:
  UploadReactor(ServiceCore* core, grpc::CallbackServerContext* context,
                v1::UploadResponse* response)
      : core_(core), context_(context), response_(response), start_(Clock::now()) {
    interrupter_.set_memory_budget(core_->options().memory_budget);
    if (absl::Status s = core_->CheckAccepting(); !s.ok()) {
      FinishOnce(s);
      return;
    }
    absl::StatusOr<Caller> caller = core_->Authorize(*context, Role::kEditor);
    if (!caller.ok()) {
      FinishOnce(caller.status());
      return;
    }
    caller_ = *std::move(caller);
    StartRead(&request_);
  }

  void OnReadDone(bool ok) override {
    if (!ok) {
      OnEnd();
      return;
    }
    absl::Status status = have_header_ ? OnData() : OnHeader();
    if (!status.ok()) {
      FinishOnce(status);
      return;
    }
    StartRead(&request_);
  }

  void OnCancel() override { interrupter_.Cancel(); }
  void OnDone() override { delete this; }

 private:
  absl::Status OnHeader() {
    if (request_.part_case() != v1::UploadRequest::kHeader) {
      return FieldError("header", "the first message must carry the header");
    }
    header_ = request_.header();
    have_header_ = true;
    const std::uint64_t limit = core_->options().max_upload_bytes;
    if (header_.total_bytes() > limit) {
      return absl::ResourceExhaustedError(
          absl::StrCat("header.total_bytes: ", header_.total_bytes(),
                       " bytes exceed the upload limit of ", limit));
    }
    if (header_.name().size() > SessionManager::kMaxNameBytes) {
      return FieldError("header.name",
                        absl::StrCat("longer than ", SessionManager::kMaxNameBytes, " bytes"));
    }
    if (!header_.name().empty() && !caller_.CanSee(header_.name())) {
      return NameOutsidePattern("header.name", header_.name());
    }
    absl::StatusOr<PointFormat> format = wire::FromProto(header_.format(), "header.format");
    if (!format.ok()) return format.status();
    format_ = *format;
    if (format_ == PointFormat::kUnknown &&
        FormatFromPath(header_.file_name()) == PointFormat::kUnknown) {
      return FieldError("header.format", "unspecified and the file name has no known extension");
    }
    bytes_.reserve(std::min<std::uint64_t>(header_.total_bytes(), 64u << 20));
    return absl::OkStatus();
  }

  absl::Status OnData() {
    if (request_.part_case() != v1::UploadRequest::kData) {
      return FieldError("data", "only the first message may carry a header");
    }
    const std::uint64_t limit = core_->options().max_upload_bytes;
    if (bytes_.size() + request_.data().size() > limit) {
      return absl::ResourceExhaustedError(
          absl::StrCat("upload exceeds the limit of ", limit, " bytes"));
    }
    bytes_.append(request_.data());
    return absl::OkStatus();
  }

  // The client half-closed (or went away): check what arrived, then parse on a worker.
  void OnEnd() {
    if (context_->IsCancelled()) {
      FinishOnce(absl::CancelledError("upload cancelled"));
      return;
    }
    if (!have_header_) {
      FinishOnce(FieldError("header", "the stream ended before the header message"));
      return;
    }
    if (header_.total_bytes() != 0 && bytes_.size() != header_.total_bytes()) {
      FinishOnce(FieldError(
          "header.total_bytes",
          absl::StrCat("announced ", header_.total_bytes(), " bytes, received ", bytes_.size())));
      return;
    }
    core_->edit_pool().Post([this] { Parse(); });
  }

  void Parse() {
    ReadOptions options;
    options.limits = core_->options().read_limits;
    options.limits.max_bytes =
        std::min<std::uint64_t>(options.limits.max_bytes, core_->options().max_upload_bytes);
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
      spdlog::info("upload {} client {}: {}", LogSafe(file_name), LogSafe(caller_.LogName()),
                   LogSafe(std::string(points.status().message())));
      FinishOnce(points.status());
      return;
    }
    if (interrupter_.cancelled()) {
      FinishOnce(absl::CancelledError("upload cancelled"));
      return;
    }
    const std::string name =
        header_.name().empty() ? NewSessionName(Stem(file_name)) : header_.name();
    if (!caller_.CanSee(name)) {
      FinishOnce(NameOutsidePattern("header.name", name));
      return;
    }
    const std::size_t count = points->size();
    absl::StatusOr<std::shared_ptr<Session>> session =
        core_->manager()->Create(name, std::move(*points));
    if (!session.ok()) {
      FinishOnce(session.status());
      return;
    }
    FillSessionInfo(**session, response_->mutable_session());
    response_->set_dropped_invalid(report.dropped_invalid);
    response_->set_format_detail(report.format_detail);
    for (const std::string& warning : report.warnings) response_->add_warnings(warning);
    response_->set_milliseconds(
        std::chrono::duration<double, std::milli>(Clock::now() - start_).count());
    spdlog::info("session {} tool upload client {}: {} points from {} ({} bytes) in {:.1f} ms",
                 (*session)->id(), LogSafe(caller_.LogName()), count, LogSafe(file_name), received,
                 response_->milliseconds());
    FinishOnce(absl::OkStatus());
  }

  void FinishOnce(const absl::Status& status) {
    if (finished_) return;
    finished_ = true;
    Finish(ToGrpcStatus(status));
  }

  ServiceCore* core_;
  grpc::CallbackServerContext* context_;
  Caller caller_;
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

}  // namespace

grpc::ServerReadReactor<v1::UploadRequest>* NewUploadReactor(ServiceCore* core,
                                                             grpc::CallbackServerContext* context,
                                                             v1::UploadResponse* response) {
  return new UploadReactor(core, context, response);
}

}  // namespace scanclean::service
