// CreateSession, ListSessions, GetSession and DeleteSession.
#include <spdlog/spdlog.h>

#include <atomic>
#include <chrono>
#include <string>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/service/calls.h"
#include "server/service/convert.h"
#include "server/service/status_map.h"
#include "server/service/unary.h"

namespace scanclean::service {
namespace {

constexpr std::size_t kMaxNameBytes = 256;

// The points of a CreateSession request (none, or a generated sample) and what they are.
absl::StatusOr<PointSet> PointsOf(const ServiceCore& core, const v1::CreateSessionRequest& request,
                                  std::string* what) {
  *what = "empty";
  if (!request.has_sample()) return PointSet();
  absl::StatusOr<SampleScanOptions> options =
      ToSampleOptions(request.sample(), core.options().read_limits.max_points);
  if (!options.ok()) return options.status();
  absl::StatusOr<PointSet> made = MakeSampleScan(*options);
  if (!made.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("sample: ", made.status().message()));
  }
  *what = absl::StrCat(made->size(), " generated points");
  return made;
}

}  // namespace

std::string NewSessionName(std::string_view hint) {
  static std::atomic<std::uint64_t> counter{0};
  std::string base(hint.empty() ? "scan" : hint);
  if (base.size() > 200) base.resize(200);
  const auto now = std::chrono::system_clock::now().time_since_epoch();
  return absl::StrCat(base, "-", std::chrono::duration_cast<std::chrono::milliseconds>(now).count(),
                      "-", counter.fetch_add(1));
}

grpc::ServerUnaryReactor* CreateSessionCall(ServiceCore* core, grpc::CallbackServerContext*,
                                            const v1::CreateSessionRequest* request,
                                            v1::SessionInfo* response) {
  return RunUnary(
      core, [core](auto task) { core->edit_pool().Post(std::move(task)); },
      [core, request, response](const Interrupter*) -> absl::Status {
        if (request->name().size() > kMaxNameBytes) {
          return FieldError("name", "longer than 256 characters");
        }
        std::string what;
        absl::StatusOr<PointSet> points = PointsOf(*core, *request, &what);
        if (!points.ok()) return points.status();
        const std::string name = request->name().empty() ? NewSessionName("scan") : request->name();
        absl::StatusOr<std::shared_ptr<Session>> session =
            core->manager()->Create(name, *std::move(points));
        if (!session.ok()) return session.status();
        FillSessionInfo(**session, response);
        spdlog::info("session {} tool create: '{}', {}", (*session)->id(), name, what);
        return absl::OkStatus();
      });
}

grpc::ServerUnaryReactor* ListSessionsCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                           const v1::ListSessionsRequest*,
                                           v1::ListSessionsResponse* response) {
  if (absl::Status s = core->CheckAccepting(); !s.ok()) return FinishNow(context, s);
  for (const SessionSummary& summary : core->manager()->List()) {
    FillSessionInfo(summary, response->add_sessions());
  }
  return FinishNow(context, absl::OkStatus());
}

grpc::ServerUnaryReactor* GetSessionCall(ServiceCore* core, grpc::CallbackServerContext*,
                                         const v1::GetSessionRequest* request,
                                         v1::SessionInfo* response) {
  return RunUnary(
      core, [core](auto task) { core->edit_pool().Post(std::move(task)); },
      [core, request, response](const Interrupter*) -> absl::Status {
        absl::StatusOr<std::shared_ptr<Session>> session =
            core->FindSession(request->session(), "session");
        if (!session.ok()) return session.status();
        FillSessionInfo(**session, response);
        return absl::OkStatus();
      });
}

grpc::ServerUnaryReactor* DeleteSessionCall(ServiceCore* core, grpc::CallbackServerContext*,
                                            const v1::DeleteSessionRequest* request) {
  return RunUnary(
      core, [core](auto task) { core->edit_pool().Post(std::move(task)); },
      [core, request](const Interrupter*) -> absl::Status {
        if (request->session().empty()) return FieldError("session", "required");
        std::string id;
        if (auto session = core->manager()->Get(request->session()); session.ok()) {
          id = (*session)->id();
        }
        if (absl::Status s = core->manager()->Delete(request->session()); !s.ok()) return s;
        if (!id.empty()) {
          core->strands().Forget(id);
          core->presence().Forget(id);
        }
        spdlog::info("session {} tool delete", id.empty() ? request->session() : id);
        return absl::OkStatus();
      });
}

}  // namespace scanclean::service
