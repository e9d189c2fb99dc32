// Download: a snapshot of the session encoded in the requested format, written in chunks.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <string>
#include <utility>

#include "proto/wire/wire_codec.h"
#include "server/core/log_text.h"
#include "server/service/calls.h"
#include "server/service/status_map.h"

namespace scanclean::service {
namespace {

using Clock = std::chrono::steady_clock;

class DownloadReactor : public grpc::ServerWriteReactor<v1::DownloadChunk> {
 public:
  DownloadReactor(ServiceCore* core, grpc::CallbackServerContext* context,
                  const v1::DownloadRequest& request)
      : core_(core), request_(request) {
    interrupter_.set_memory_budget(core_->options().memory_budget);
    if (absl::Status s = core_->CheckAccepting(); !s.ok()) {
      Finish(ToGrpcStatus(s));
      return;
    }
    absl::StatusOr<Caller> caller = core_->Authorize(*context, Role::kViewer);
    if (!caller.ok()) {
      Finish(ToGrpcStatus(caller.status()));
      return;
    }
    caller_ = *std::move(caller);
    core_->edit_pool().Post([this] { Find(); });
  }

  void OnWriteDone(bool ok) override {
    if (!ok) {
      Finish(ToGrpcStatus(absl::CancelledError("the client stopped reading")));
      return;
    }
    Next();
  }
  void OnCancel() override { interrupter_.Cancel(); }
  void OnDone() override { delete this; }

 private:
  // Finds (or loads) the session, then encodes on its reader lane: the downloads of one
  // session hold a bounded number of threads (ServiceOptions::session_readers).
  void Find() {
    absl::StatusOr<std::shared_ptr<Session>> session =
        core_->FindSession(caller_, request_.session(), "session");
    if (!session.ok()) {
      Finish(ToGrpcStatus(session.status()));
      return;
    }
    core_->strands().Readers((*session)->id())->Post([this, session = *session] {
      if (absl::Status s = Encode(*session); !s.ok()) {
        Finish(ToGrpcStatus(s));
        return;
      }
      Next();
    });
  }

  // Encodes the file into data_.
  absl::Status Encode(const Session& session) {
    const Clock::time_point start = Clock::now();
    absl::StatusOr<PointFormat> format = wire::FromProto(request_.format(), "format");
    if (!format.ok()) return format.status();
    if (*format == PointFormat::kUnknown) return FieldError("format", "required");
    WriteOptions options;
    options.format = *format;
    options.binary = !request_.ascii();
    // The last committed version, in ascending id order (the file order of an import; the
    // session itself stores its points in spatial order): neither a running tool nor later
    // edits hold it up.
    std::size_t points = 0;
    absl::StatusOr<std::string> data = absl::InternalError("not written");
    {
      auto [copy, version] = session.Snapshot();
      points = copy.size();
      version_ = version;
      data = WritePointBuffer(copy, *format, options, &interrupter_, &report_);
    }
    if (!data.ok()) return data.status();
    data_ = *std::move(data);
    spdlog::info("session {} tool download client {}: {} points as {} ({} bytes) in {:.1f} ms",
                 session.id(), LogSafe(caller_.LogName()), points, FormatName(*format),
                 data_.size(),
                 std::chrono::duration<double, std::milli>(Clock::now() - start).count());
    return absl::OkStatus();
  }

  void Next() {
    if (interrupter_.cancelled()) {
      Finish(ToGrpcStatus(absl::CancelledError("download cancelled")));
      return;
    }
    if (offset_ >= data_.size() && offset_ > 0) {
      Finish(grpc::Status::OK);
      return;
    }
    const std::size_t n = std::min(core_->options().download_chunk_bytes, data_.size() - offset_);
    chunk_.Clear();
    if (offset_ == 0) {
      chunk_.set_total_bytes(data_.size());
      chunk_.set_version(version_);
      wire::ToProto(report_, chunk_.mutable_summary());
    }
    chunk_.set_data(data_.substr(offset_, n));
    offset_ += n;
    if (data_.empty()) offset_ = 1;  // one empty chunk, then done
    StartWrite(&chunk_);
  }

  ServiceCore* core_;
  v1::DownloadRequest request_;
  Caller caller_;
  std::string data_;
  std::uint64_t version_ = 0;
  WriteReport report_;
  std::size_t offset_ = 0;
  v1::DownloadChunk chunk_;
  Interrupter interrupter_;
};

}  // namespace

grpc::ServerWriteReactor<v1::DownloadChunk>* NewDownloadReactor(
    ServiceCore* core, grpc::CallbackServerContext* context, const v1::DownloadRequest* request) {
  return new DownloadReactor(core, context, *request);
}

}  // namespace scanclean::service
