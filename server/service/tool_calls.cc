// Apply, Undo, Redo, Select and ListTools.
#include <spdlog/spdlog.h>

#include <optional>
#include <string>
#include <utility>

#include "proto/wire/wire_codec.h"
#include "server/core/log_text.h"
#include "server/service/calls.h"
#include "server/service/convert.h"
#include "server/service/progress.h"
#include "server/service/status_map.h"
#include "server/service/tool_run.h"
#include "server/service/unary.h"

namespace scanclean::service {
namespace {

// Runs a selection change (op and, for ADD/SUBTRACT, its brush) and returns the selection's
// size after it.
absl::StatusOr<std::size_t> ChangeSelection(Session& session, const std::string& client,
                                            v1::SelectOp op, const std::optional<Brush>& brush) {
  switch (op) {
    case v1::SELECT_OP_ADD:
    case v1::SELECT_OP_SUBTRACT:
      return session.SelectBrush(client, *brush,
                                 op == v1::SELECT_OP_ADD ? SelectOp::kAdd : SelectOp::kSubtract);
    case v1::SELECT_OP_CLEAR:
      session.ClearSelection(client);
      return 0;
    default:
      return session.InvertSelection(client);
  }
}

// The brush of a SelectRequest (none for CLEAR and INVERT); INVALID_ARGUMENT for a missing
// brush or op.
absl::StatusOr<std::optional<Brush>> SelectBrushOf(const v1::SelectRequest& request) {
  switch (request.op()) {
    case v1::SELECT_OP_ADD:
    case v1::SELECT_OP_SUBTRACT: {
      if (!request.has_brush()) return FieldError("brush", "required for ADD and SUBTRACT");
      absl::StatusOr<Brush> brush = wire::FromProto(request.brush(), "brush");
      if (!brush.ok()) return brush.status();
      return std::optional<Brush>(*brush);
    }
    case v1::SELECT_OP_CLEAR:
    case v1::SELECT_OP_INVERT:
      return std::optional<Brush>();
    default:
      return FieldError("op", "required (ADD, SUBTRACT, CLEAR or INVERT)");
  }
}

}  // namespace

grpc::ServerUnaryReactor* ApplyCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                    const v1::ToolRequest* request, v1::ToolResponse* response) {
  absl::StatusOr<Caller> caller = core->Authorize(*context, Role::kEditor);
  if (!caller.ok()) return FinishNow(context, caller.status());
  absl::StatusOr<std::string> client = caller->ClientFor(request->client());
  if (!client.ok()) return FinishNow(context, client.status());
  absl::StatusOr<std::shared_ptr<Session>> session =
      core->FindSession(*caller, request->session(), "session");
  if (!session.ok()) return FinishNow(context, session.status());
  absl::StatusOr<ToolRequest> tool = ToToolRequest(*request);
  if (!tool.ok()) return FinishNow(context, tool.status());
  std::shared_ptr<Strand> strand = core->strands().Get((*session)->id());
  const Deadline deadline = context->deadline();
  const std::uint64_t fingerprint = FingerprintOf(*request);
  return RunUnary(
      core, [strand](auto task) { strand->Post(std::move(task)); },
      [core, session = *session, tool = std::move(*tool), client = *std::move(client), deadline,
       fingerprint, request, response](Interrupter* interrupter) -> absl::Status {
        return RunOncePerRequestId(core, *session, client, request->request_id(), fingerprint,
                                   response, [&](v1::ToolResponse* out) -> absl::Status {
                                     ToolRunInfo info;
                                     absl::StatusOr<ApplyResult> result =
                                         RunLimitedToolRequest(core, session.get(), tool, client,
                                                               interrupter, deadline, &info);
                                     RecordToolOutcome(core, *session, tool.tool, client,
                                                       request->request_id(), result, info);
                                     if (!result.ok()) return result.status();
                                     FillToolResponse(*result, request->request_id(), out);
                                     out->set_cached(info.scores_cached);
                                     return absl::OkStatus();
                                   });
      },
      MakeProgressSink(core, (*session)->id(), request->request_id(), request->tool()));
}

grpc::ServerUnaryReactor* UndoRedoCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                       const v1::UndoRequest* request, v1::ToolResponse* response,
                                       bool redo) {
  absl::StatusOr<Caller> caller = core->Authorize(*context, Role::kEditor);
  if (!caller.ok()) return FinishNow(context, caller.status());
  absl::StatusOr<std::string> client = caller->ClientFor(request->client());
  if (!client.ok()) return FinishNow(context, client.status());
  absl::StatusOr<std::shared_ptr<Session>> session =
      core->FindSession(*caller, request->session(), "session");
  if (!session.ok()) return FinishNow(context, session.status());
  std::shared_ptr<Strand> strand = core->strands().Get((*session)->id());
  return RunUnary(
      core, [strand](auto task) { strand->Post(std::move(task)); },
      [core, session = *session, client = *std::move(client), request_id = request->request_id(),
       response, redo](const Interrupter*) -> absl::Status {
        return RunOncePerRequestId(core, *session, client, request_id, FingerprintOfUndo(redo),
                                   response, [&](v1::ToolResponse* out) -> absl::Status {
                                     absl::StatusOr<ApplyResult> result =
                                         redo ? session->Redo(client) : session->Undo(client);
                                     RecordToolOutcome(core, *session, redo ? "redo" : "undo",
                                                       client, request_id, result);
                                     if (!result.ok()) return result.status();
                                     FillToolResponse(*result, request_id, out);
                                     return absl::OkStatus();
                                   });
      });
}

grpc::ServerUnaryReactor* SelectCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                     const v1::SelectRequest* request,
                                     v1::SelectResponse* response) {
  absl::StatusOr<Caller> caller = core->Authorize(*context, Role::kEditor);
  if (!caller.ok()) return FinishNow(context, caller.status());
  absl::StatusOr<std::string> client = caller->ClientFor(request->client());
  if (!client.ok()) return FinishNow(context, client.status());
  absl::StatusOr<std::shared_ptr<Session>> session =
      core->FindSession(*caller, request->session(), "session");
  if (!session.ok()) return FinishNow(context, session.status());
  absl::StatusOr<std::optional<Brush>> brush = SelectBrushOf(*request);
  if (!brush.ok()) return FinishNow(context, brush.status());
  std::shared_ptr<Strand> strand = core->strands().Get((*session)->id());
  const v1::SelectOp op = request->op();
  return RunUnary(
      core, [strand](auto task) { strand->Post(std::move(task)); },
      [session = *session, client = *std::move(client), brush = *brush, op,
       response](const Interrupter*) {
        absl::StatusOr<std::size_t> selected = ChangeSelection(*session, client, op, brush);
        if (!selected.ok()) return selected.status();
        response->set_selected(*selected);
        response->set_version(session->version());
        spdlog::debug("session {} tool select client {}: {} selected", session->id(),
                      LogSafe(client), *selected);
        return absl::OkStatus();
      });
}

grpc::ServerUnaryReactor* ListToolsCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                        v1::ListToolsResponse* response) {
  if (absl::StatusOr<Caller> caller = core->Authorize(*context, Role::kViewer); !caller.ok()) {
    return FinishNow(context, caller.status());
  }
  for (const ToolInfo& info : scanclean::ListTools()) {
    v1::ToolDescription* tool = response->add_tools();
    tool->set_name(info.name);
    tool->set_summary(info.summary);
    for (const OptionInfo& p : info.params) wire::ToProto(p, tool->add_params());
  }
  return FinishNow(context, absl::OkStatus());
}

grpc::ServerUnaryReactor* UpdatePresenceCall(ServiceCore* core,
                                             grpc::CallbackServerContext* context,
                                             const v1::PresenceRequest* request,
                                             v1::PresenceResponse* response) {
  if (absl::Status s = core->CheckAccepting(); !s.ok()) return FinishNow(context, s);
  // Everyone who may watch a session may say that they are there (a viewer's brush is where it
  // looks); the client is the caller's identity or one of its sub-clients, as in every call.
  absl::StatusOr<Caller> caller = core->Authorize(*context, Role::kViewer);
  if (!caller.ok()) return FinishNow(context, caller.status());
  absl::StatusOr<std::string> client = caller->ClientFor(request->client());
  if (!client.ok()) return FinishNow(context, client.status());
  absl::StatusOr<std::shared_ptr<Session>> session =
      core->FindSession(*caller, request->session(), "session");
  if (!session.ok()) return FinishNow(context, session.status());
  if (request->label().size() > kMaxPresenceLabelBytes) {
    return FinishNow(context,
                     FieldError("label", absl::StrCat("at most ", kMaxPresenceLabelBytes,
                                                      " bytes, got ", request->label().size())));
  }
  std::optional<v1::Brush> brush;
  if (request->has_brush() && !request->leave()) {
    absl::StatusOr<Brush> parsed = wire::FromProto(request->brush(), "brush");
    if (!parsed.ok()) return FinishNow(context, parsed.status());
    brush = request->brush();
  }
  absl::StatusOr<v1::PresenceEvent> present =
      core->presence().Update((*session)->id(), *client, request->label(), brush, request->leave(),
                              PresenceBoard::Clock::now());
  if (!present.ok()) return FinishNow(context, present.status());
  core->counters().presence_updates.fetch_add(1, std::memory_order_relaxed);
  PublishPresence(core->watchers(), (*session)->id(), *present);
  response->set_clients(static_cast<std::uint32_t>(present->clients_size()));
  return FinishNow(context, absl::OkStatus());
}

}  // namespace scanclean::service
