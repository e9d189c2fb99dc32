#include "client/lib/edit_stream.h"

#include <random>

#include "absl/strings/str_cat.h"

namespace scanclean::client {

ToolResult FromToolResponse(const v1::ToolResponse& r) {
  ToolResult out;
  out.version = r.version();
  out.removed = r.removed();
  out.changed = r.changed();
  out.added = r.added();
  out.points = r.point_count();
  out.milliseconds = r.milliseconds();
  out.stats.insert(r.stats().begin(), r.stats().end());
  return out;
}

namespace {

// A random first request id with room for 2^20 requests after it.
std::uint64_t RandomFirstId() {
  std::random_device random;
  const std::uint64_t high = (static_cast<std::uint64_t>(random()) << 32) | random();
  return (high >> 21 << 20) | 1;
}

}  // namespace

EditStream::EditStream(const SessionHandle& session, std::uint64_t first_request_id)
    : session_(session.id()),
      client_(session.client()),
      first_id_(first_request_id != 0 ? first_request_id : RandomFirstId()) {
  stream_ = session.stub()->Edit(&context_);
  reader_ = std::thread([this] { Read(); });
}

EditStream::~EditStream() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (!writes_done_) stream_->WritesDone();
    writes_done_ = true;
  }
  reader_.join();
  stream_->Finish().IgnoreError();
}

void EditStream::Read() {
  v1::ToolResponse response;
  while (stream_->Read(&response)) {
    std::lock_guard<std::mutex> lock(mu_);
    answers_.push_back(response);
    cv_.notify_all();
  }
  std::lock_guard<std::mutex> lock(mu_);
  read_ended_ = true;
  cv_.notify_all();
}

absl::StatusOr<std::uint64_t> EditStream::Send(const std::string& tool,
                                               const SessionHandle::Params& params,
                                               const Scope& scope) {
  std::uint64_t id = 0;
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (read_ended_ || writes_done_) return absl::UnavailableError("the edit stream has ended");
    id = first_id_ + sent_++;
  }
  v1::ToolRequest request;
  FillToolRequest(session_, id, tool, params, scope, client_, &request);
  if (!stream_->Write(request)) return absl::UnavailableError("the edit stream has broken");
  return id;
}

absl::StatusOr<std::vector<ToolResult>> EditStream::WaitAll(std::chrono::milliseconds timeout) {
  std::unique_lock<std::mutex> lock(mu_);
  if (!cv_.wait_for(lock, timeout, [this] { return answers_.size() >= sent_ || read_ended_; })) {
    return absl::DeadlineExceededError(
        absl::StrCat(answers_.size(), " of ", sent_, " edit requests answered in time"));
  }
  std::vector<ToolResult> results;
  for (const v1::ToolResponse& r : answers_) {
    if (r.error_code() != 0) {
      return absl::Status(static_cast<absl::StatusCode>(r.error_code()),
                          absl::StrCat("request ", r.request_id(), ": ", r.error_message()));
    }
    results.push_back(FromToolResponse(r));
  }
  if (results.size() < sent_) {
    return absl::UnavailableError(
        absl::StrCat("the edit stream ended after ", results.size(), " of ", sent_, " answers"));
  }
  return results;
}

void EditStream::Cancel() { context_.TryCancel(); }

std::uint64_t EditStream::sent() const {
  std::lock_guard<std::mutex> lock(mu_);
  return sent_;
}

bool EditStream::ended() const {
  std::lock_guard<std::mutex> lock(mu_);
  return read_ended_;
}

std::uint64_t EditStream::answered() const {
  std::lock_guard<std::mutex> lock(mu_);
  return answers_.size();
}

std::uint64_t EditStream::latest_version() const {
  std::lock_guard<std::mutex> lock(mu_);
  return answers_.empty() ? 0 : answers_.back().version();
}

}  // namespace scanclean::client
