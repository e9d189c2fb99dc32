// CreateSession, ListSessions, GetSession and DeleteSession.
#include <spdlog/spdlog.h>

#include <atomic>
#include <chrono>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/core/log_text.h"
#include "server/core/status_util.h"
#include "server/service/calls.h"
#include "server/service/convert.h"
#include "server/service/session_page.h"
#include "server/service/status_map.h"
#include "server/service/unary.h"

namespace scanclean::service {
namespace {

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

absl::Status NameOutsidePattern(std::string_view field, std::string_view name) {
  return absl::PermissionDeniedError(
      absl::StrCat("permission denied: ", AbslView(field), ": '", AbslView(name),
                   "' is outside the sessions this caller may create"));
}

std::string NewSessionName(std::string_view hint) {
  static std::atomic<std::uint64_t> counter{0};
  std::string base(hint.empty() ? "scan" : hint);
  if (base.size() > 200) base.resize(200);
  const auto now = std::chrono::system_clock::now().time_since_epoch();
  return absl::StrCat(base, "-", std::chrono::duration_cast<std::chrono::milliseconds>(now).count(),
                      "-", counter.fetch_add(1));
}

grpc::ServerUnaryReactor* CreateSessionCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                            const v1::CreateSessionRequest* request,
                                            v1::SessionInfo* response) {
  absl::StatusOr<Caller> caller = core->Authorize(*context, Role::kEditor);
  if (!caller.ok()) return FinishNow(context, caller.status());
  return RunUnary(
      core, [core](auto task) { core->edit_pool().Post(std::move(task)); },
      [core, caller = *std::move(caller), request, response](const Interrupter*) -> absl::Status {
        if (request->name().size() > SessionManager::kMaxNameBytes) {
          return FieldError("name",
                            absl::StrCat("longer than ", SessionManager::kMaxNameBytes, " bytes"));
        }
        if (!request->name().empty() && !caller.CanSee(request->name())) {
          return NameOutsidePattern("name", request->name());
        }
        std::string what;
        absl::StatusOr<PointSet> points = PointsOf(*core, *request, &what);
        if (!points.ok()) return points.status();
        const std::string name = request->name().empty() ? NewSessionName("scan") : request->name();
        if (!caller.CanSee(name)) return NameOutsidePattern("name", name);
        absl::StatusOr<std::shared_ptr<Session>> session =
            core->manager()->Create(name, *std::move(points));
        if (!session.ok()) return session.status();
        FillSessionInfo(**session, response);
        spdlog::info("session {} tool create client {}: '{}', {}", (*session)->id(),
                     LogSafe(caller.LogName()), LogSafe(name), what);
        return absl::OkStatus();
      });
}

grpc::ServerUnaryReactor* ListSessionsCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                           const v1::ListSessionsRequest* request,
                                           v1::ListSessionsResponse* response) {
  if (absl::Status s = core->CheckAccepting(); !s.ok()) return FinishNow(context, s);
  absl::StatusOr<Caller> caller = core->Authorize(*context, Role::kViewer);
  if (!caller.ok()) return FinishNow(context, caller.status());
  std::vector<SessionSummary> visible;
  for (SessionSummary& summary : core->manager()->List()) {
    if (caller->CanSee(summary.name)) visible.push_back(std::move(summary));
  }
  absl::StatusOr<SessionPage> page = PageOf(visible, request->page_size(), request->page_token());
  if (!page.ok()) return FinishNow(context, page.status());
  for (std::size_t i = page->begin; i < page->end; ++i) {
    FillSessionInfo(visible[i], response->add_sessions());
  }
  response->set_next_page_token(page->next_token);
  return FinishNow(context, absl::OkStatus());
}

grpc::ServerUnaryReactor* GetSessionCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                         const v1::GetSessionRequest* request,
                                         v1::SessionInfo* response) {
  absl::StatusOr<Caller> caller = core->Authorize(*context, Role::kViewer);
  if (!caller.ok()) return FinishNow(context, caller.status());
  return RunUnary(
      core, [core](auto task) { core->edit_pool().Post(std::move(task)); },
      [core, caller = *std::move(caller), request, response](const Interrupter*) -> absl::Status {
        absl::StatusOr<std::shared_ptr<Session>> session =
            core->FindSession(caller, request->session(), "session");
        if (!session.ok()) return session.status();
        FillSessionInfo(**session, response);
        for (const PresenceCount& p : core->streams().Of((*session)->id())) {
          v1::Presence* out = response->add_presence();
          out->set_client(p.client);
          out->set_watch_streams(static_cast<std::uint32_t>(p.watch_streams));
          out->set_edit_streams(static_cast<std::uint32_t>(p.edit_streams));
        }
        return absl::OkStatus();
      });
}

grpc::ServerUnaryReactor* DeleteSessionCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                            const v1::DeleteSessionRequest* request) {
  absl::StatusOr<Caller> caller = core->Authorize(*context, Role::kAdmin);
  if (!caller.ok()) return FinishNow(context, caller.status());
  return RunUnary(
      core, [core](auto task) { core->edit_pool().Post(std::move(task)); },
      [core, caller = *std::move(caller), request](const Interrupter*) -> absl::Status {
        if (request->session().empty()) return FieldError("session", "required");
        absl::StatusOr<SessionRef> ref = core->manager()->Resolve(request->session());
        if (!ref.ok()) return ref.status();
        if (absl::Status s = core->manager()->Delete(ref->id); !s.ok()) return s;
        core->OnSessionDeleted(ref->id, ref->name);
        spdlog::info("session {} tool delete client {}", ref->id, LogSafe(caller.LogName()));
        return absl::OkStatus();
      });
}

}  // namespace scanclean::service
