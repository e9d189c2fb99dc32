// ClassifyOutliers: the outlier criteria of a scope for an interactive preview (paper
// §5.3.4), answered from the session's score cache when it is valid. The scores are computed
// on the session's strand (after the edits queued before it), quantised once, then written in
// chunks with one write in flight.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <bit>
#include <chrono>
#include <cstring>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/core/log_text.h"
#include "server/core/status_util.h"
#include "server/service/calls.h"
#include "server/service/convert.h"
#include "server/service/deadline.h"
#include "server/service/status_map.h"
#include "server/session/outlier_cache.h"
#include "server/tools/outliers/outliers.h"
#include "server/tools/outliers/select.h"

namespace scanclean::service {
namespace {

static_assert(std::endian::native == std::endian::little,
              "the score chunks are memcpy'd to the little-endian wire layout");

using Clock = std::chrono::steady_clock;

constexpr std::uint32_t kDefaultChunkPoints = 65536;

template <typename T>
std::string PackRange(const std::vector<T>& values, std::size_t begin, std::size_t count) {
  std::string out(count * sizeof(T), '\0');
  if (count > 0) std::memcpy(out.data(), values.data() + begin, count * sizeof(T));
  return out;
}

class ClassifyReactor : public grpc::ServerWriteReactor<v1::ClassifyOutliersChunk> {
 public:
  ClassifyReactor(ServiceCore* core, grpc::CallbackServerContext* context,
                  const v1::ClassifyOutliersRequest& request)
      : core_(core),
        with_combined_(request.with_combined()),
        chunk_points_(request.chunk_points() == 0 ? kDefaultChunkPoints : request.chunk_points()),
        deadline_(context->deadline()) {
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
    absl::StatusOr<std::string> client = caller->ClientFor(request.client());
    if (!client.ok()) {
      Finish(ToGrpcStatus(client.status()));
      return;
    }
    absl::StatusOr<std::shared_ptr<Session>> session =
        core_->FindSession(*caller, request.session(), "session");
    if (!session.ok()) {
      Finish(ToGrpcStatus(session.status()));
      return;
    }
    session_ = *std::move(session);
    // The same parameters, scope rules and messages as an `outliers` tool request.
    v1::ToolRequest as_tool;
    as_tool.set_tool("outliers");
    as_tool.mutable_params()->insert(request.params().begin(), request.params().end());
    if (request.has_scope()) *as_tool.mutable_scope() = request.scope();
    absl::StatusOr<ToolRequest> tool = ToToolRequest(as_tool);
    if (!tool.ok()) {
      Finish(ToGrpcStatus(tool.status()));
      return;
    }
    absl::StatusOr<OutlierOptions> options = ParseOutlierOptions(tool->params);
    if (!options.ok()) {
      Finish(ToGrpcStatus(options.status()));
      return;
    }
    scope_ = tool->scope;
    options_ = *options;
    client_ = *std::move(client);
    core_->strands().Get(session_->id())->Post([this] { Compute(); });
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
  void Compute() {
    const Clock::time_point start = Clock::now();
    const absl::Status startable = CheckBeforeStart("outliers", deadline_, &interrupter_);
    // Not constructed from `startable`: a StatusOr holds an error or a value, never OK alone.
    absl::StatusOr<CachedOutlierScores> result = absl::CancelledError("outliers: not run");
    if (!startable.ok()) result = startable;
    std::uint64_t version = 0;
    const ToolTimeLimit limit(&core_->cancel_timer(), core_->options().max_tool_seconds,
                              &interrupter_);
    if (startable.ok()) {
      session_->ReadAt(client_, [&](const SessionView& view, std::uint64_t at) {
        version = at;
        result = ClassifyOutliersCached(session_->outlier_cache(), view, client_, scope_, options_,
                                        &interrupter_);
      });
    }
    if (!result.ok()) {
      const absl::Status status =
          limit.Explain(ExplainCancellation(result.status(), "outliers", deadline_), "outliers");
      spdlog::info("session {} tool classify client {}: {}", session_->id(), LogSafe(client_),
                   std::string(status.message()));
      Finish(ToGrpcStatus(status));
      return;
    }
    const OutlierScores& scores = *result->scores;
    ServiceCounters& counters = core_->counters();
    (result->cached ? counters.outlier_scores_reused : counters.outlier_classifications)
        .fetch_add(1);
    const std::vector<float> combined = CombineScores(scores, options_.combination);
    const std::size_t would_remove = CountOutliers(scores, combined, options_);
    ids_ = scores.ids;
    plane_ = QuantizeScores(scores.plane);
    miniball_ = QuantizeScores(scores.miniball);
    reciprocity_ = QuantizeScores(scores.reciprocity);
    statistical_ = QuantizeScores(scores.statistical);
    if (with_combined_) combined_ = QuantizeScores(combined);
    const double ms = std::chrono::duration<double, std::milli>(Clock::now() - start).count();
    chunk_.set_version(version);
    chunk_.set_count(ids_.size());
    chunk_.set_would_remove(would_remove);
    chunk_.set_cached(result->cached);
    chunk_.set_milliseconds(ms);
    for (const auto& [key, value] : OutlierStats(scores, options_)) {
      (*chunk_.mutable_stats())[key] = value;
    }
    spdlog::info(
        "session {} tool classify client {}: {} points (k {}, skip {}, {}) at version "
        "{}, {} over the cut, {:.1f} ms",
        session_->id(), LogSafe(client_), ids_.size(), scores.k, scores.skip,
        result->cached ? "cached" : "classified", version, would_remove, ms);
    Next();
  }

  void Next() {
    if (interrupter_.cancelled()) {
      Finish(ToGrpcStatus(absl::CancelledError("outliers: cancelled")));
      return;
    }
    if (offset_ >= ids_.size() && sent_any_) {
      Finish(grpc::Status::OK);
      return;
    }
    if (sent_any_) chunk_.Clear();  // the header fields stay in the first message only
    const std::size_t n = std::min<std::size_t>(chunk_points_, ids_.size() - offset_);
    chunk_.set_offset(offset_);
    chunk_.set_points(static_cast<std::uint32_t>(n));
    chunk_.set_ids(PackRange(ids_, offset_, n));
    chunk_.set_plane(PackRange(plane_, offset_, n));
    chunk_.set_miniball(PackRange(miniball_, offset_, n));
    chunk_.set_reciprocity(PackRange(reciprocity_, offset_, n));
    chunk_.set_statistical(PackRange(statistical_, offset_, n));
    if (with_combined_) chunk_.set_combined(PackRange(combined_, offset_, n));
    offset_ += n;
    sent_any_ = true;
    StartWrite(&chunk_);
  }

  ServiceCore* core_;
  const bool with_combined_;
  const std::uint32_t chunk_points_;
  const Deadline deadline_;
  std::shared_ptr<Session> session_;
  ToolScope scope_;
  OutlierOptions options_;
  std::string client_;
  Interrupter interrupter_;

  std::vector<PointId> ids_;
  std::vector<std::uint16_t> plane_, miniball_, reciprocity_, statistical_, combined_;
  std::size_t offset_ = 0;
  bool sent_any_ = false;
  v1::ClassifyOutliersChunk chunk_;
};

}  // namespace

grpc::ServerWriteReactor<v1::ClassifyOutliersChunk>* NewClassifyReactor(
    ServiceCore* core, grpc::CallbackServerContext* context,
    const v1::ClassifyOutliersRequest* request) {
  return new ClassifyReactor(core, context, *request);
}

}  // namespace scanclean::service
