// The Edit stream: tool requests in, responses out in request order, one write in flight.
#include <spdlog/spdlog.h>

#include <chrono>
#include <map>
#include <memory>
#include <mutex>
#include <string>

#include "absl/strings/str_cat.h"
#include "server/service/calls.h"
#include "server/service/convert.h"
#include "server/service/progress.h"
#include "server/service/status_map.h"
#include "server/service/tool_run.h"

namespace scanclean::service {
namespace {

class EditReactor;

// Everything the stream's tasks touch; it outlives the reactor when tasks are still queued.
struct EditState {
  ServiceCore* core = nullptr;
  grpc::CallbackServerContext* context = nullptr;  // valid in the reactor's callbacks
  Deadline deadline;
  // Who opened the stream, checked again when the token table was replaced since.
  Caller caller;
  std::uint64_t auth_generation = 0;

  std::mutex mu;
  EditReactor* reactor = nullptr;  // null once the call is done
  bool read_pending = false;       // a StartRead is outstanding
  bool reads_done = false;         // the client half-closed (or the stream broke)
  bool write_in_flight = false;
  bool finished = false;  // Finish was called (or is about to be)
  grpc::Status final_status = grpc::Status::OK;
  std::uint64_t next_seq = 0;                       // sequence number of the next request read
  std::uint64_t next_to_send = 0;                   // sequence number of the next response to write
  std::map<std::uint64_t, v1::ToolResponse> ready;  // completed, waiting for their turn
  std::map<std::uint64_t, std::shared_ptr<Interrupter>> running;
  // Sessions this stream has used, by the name the client gave.
  std::map<std::string, std::shared_ptr<Session>, std::less<>> sessions;
  // This stream in the presence of each (session id, client) it sent requests for.
  std::map<std::pair<std::string, std::string>, PresenceTable::Entry> presence;
};

class EditReactor : public grpc::ServerBidiReactor<v1::ToolRequest, v1::ToolResponse> {
 public:
  EditReactor(ServiceCore* core, grpc::CallbackServerContext* context)
      : state_(std::make_shared<EditState>()) {
    state_->core = core;
    state_->context = context;
    state_->deadline = context->deadline();
    state_->reactor = this;
    if (absl::Status s = core->CheckAccepting(); !s.ok()) {
      state_->finished = true;
      Finish(ToGrpcStatus(s));
      return;
    }
    if (core->options().authenticator != nullptr) {
      state_->auth_generation = core->options().authenticator->generation();
    }
    absl::StatusOr<Caller> caller = core->Authorize(*context, Role::kEditor);
    if (!caller.ok()) {
      state_->finished = true;
      Finish(ToGrpcStatus(caller.status()));
      return;
    }
    state_->caller = *std::move(caller);
    state_->read_pending = true;
    StartRead(&request_);
  }

  void OnReadDone(bool ok) override {
    std::shared_ptr<EditState> st = state_;
    if (!ok) {
      {
        std::lock_guard<std::mutex> lock(st->mu);
        st->read_pending = false;
        st->reads_done = true;
      }
      Pump(st);
      return;
    }
    std::uint64_t seq;
    {
      std::lock_guard<std::mutex> lock(st->mu);
      st->read_pending = false;
      seq = st->next_seq++;
    }
    Dispatch(st, seq, request_);
    Pump(st);  // also restarts reading when the window allows
  }

  void OnWriteDone(bool ok) override {
    std::shared_ptr<EditState> st = state_;
    {
      std::lock_guard<std::mutex> lock(st->mu);
      st->write_in_flight = false;
      if (!ok && !st->finished) {
        st->reads_done = true;
        st->final_status = ToGrpcStatus(absl::CancelledError("the client went away"));
        CancelAllLocked(*st);
      }
    }
    Pump(st);
  }

  void OnCancel() override {
    std::shared_ptr<EditState> st = state_;
    {
      std::lock_guard<std::mutex> lock(st->mu);
      CancelAllLocked(*st);
      st->reads_done = true;
      st->final_status = ToGrpcStatus(absl::CancelledError("the call was cancelled"));
      // Do not wait for queued tools: their responses can no longer be delivered.
      st->ready.clear();
      st->next_to_send = st->next_seq;
    }
    Pump(st);
  }

  void OnDone() override {
    {
      std::lock_guard<std::mutex> lock(state_->mu);
      state_->reactor = nullptr;
      CancelAllLocked(*state_);
      state_->presence.clear();
    }
    delete this;
  }

  // Writes the next response in order, resumes reading, or finishes the stream.
  static void Pump(const std::shared_ptr<EditState>& st) {
    EditReactor* reactor = nullptr;
    bool write = false, read = false, finish = false;
    grpc::Status status;
    {
      std::lock_guard<std::mutex> lock(st->mu);
      if (st->reactor == nullptr || st->finished) return;
      reactor = st->reactor;
      if (!st->write_in_flight) {
        auto it = st->ready.find(st->next_to_send);
        if (it != st->ready.end()) {
          reactor->response_ = std::move(it->second);
          st->ready.erase(it);
          ++st->next_to_send;
          st->write_in_flight = write = true;
        }
      }
      const std::uint64_t outstanding = st->next_seq - st->next_to_send;
      if (!st->reads_done && !st->read_pending &&
          outstanding <
              static_cast<std::uint64_t>(std::max(1, st->core->options().edit_max_in_flight))) {
        st->read_pending = read = true;
      }
      if (!write && !st->write_in_flight && st->reads_done && !st->read_pending &&
          st->next_to_send == st->next_seq) {
        st->finished = finish = true;
        status = st->final_status;
      }
    }
    if (write) reactor->StartWrite(&reactor->response_);
    if (read) reactor->StartRead(&reactor->request_);
    if (finish) reactor->Finish(status);
  }

 private:
  static void CancelAllLocked(EditState& st) {
    for (auto& [seq, interrupter] : st.running) interrupter->Cancel();
  }

  static void Complete(const std::shared_ptr<EditState>& st, std::uint64_t seq,
                       v1::ToolResponse response) {
    {
      std::lock_guard<std::mutex> lock(st->mu);
      st->running.erase(seq);
      if (seq >= st->next_to_send) st->ready.emplace(seq, std::move(response));
    }
    Pump(st);
  }

  // After the token table was replaced (SIGHUP), authenticates the stream's caller again: a
  // revoked token or a lowered role stops the next request, and the sessions looked up under
  // the old rights are looked up again. Runs in OnReadDone (the context is valid).
  static absl::Status RecheckCaller(const std::shared_ptr<EditState>& st) {
    const Authenticator* auth = st->core->options().authenticator.get();
    if (auth == nullptr) return absl::OkStatus();
    const std::uint64_t generation = auth->generation();
    if (generation == st->auth_generation) return absl::OkStatus();
    absl::StatusOr<Caller> caller = st->core->Authorize(*st->context, Role::kEditor);
    if (!caller.ok()) return caller.status();
    std::lock_guard<std::mutex> lock(st->mu);
    st->caller = *std::move(caller);
    st->auth_generation = generation;
    st->sessions.clear();
    return absl::OkStatus();
  }

  // Validates the request here and hands the tool work to the session's strand.
  static void Dispatch(const std::shared_ptr<EditState>& st, std::uint64_t seq,
                       const v1::ToolRequest& request) {
    ServiceCore* core = st->core;
    const std::uint64_t request_id = request.request_id();
    if (absl::Status s = core->CheckAccepting(); !s.ok()) {
      Complete(st, seq, ToolErrorResponse(request_id, s));
      return;
    }
    if (absl::Status s = RecheckCaller(st); !s.ok()) {
      Complete(st, seq, ToolErrorResponse(request_id, s));
      return;
    }
    absl::StatusOr<std::string> client = st->caller.ClientFor(request.client());
    if (!client.ok()) {
      Complete(st, seq, ToolErrorResponse(request_id, client.status()));
      return;
    }
    std::shared_ptr<Session> session;
    {
      std::lock_guard<std::mutex> lock(st->mu);
      auto it = st->sessions.find(request.session());
      if (it != st->sessions.end()) session = it->second;
    }
    // A session deleted since this stream last used it: look the name up again (the answer
    // names the deletion unless another session has the name now).
    std::shared_ptr<Session> deleted;
    if (session != nullptr && session->closed()) {
      deleted = std::move(session);
      std::lock_guard<std::mutex> lock(st->mu);
      st->sessions.erase(request.session());
    }
    if (session == nullptr) {
      absl::StatusOr<std::shared_ptr<Session>> found =
          core->FindSession(st->caller, request.session(), "session");
      if (!found.ok()) {
        const absl::Status status =
            deleted != nullptr && absl::IsNotFound(found.status())
                ? ServiceCore::SessionDeleted(deleted->id(), deleted->name())
                : found.status();
        Complete(st, seq, ToolErrorResponse(request_id, status));
        return;
      }
      session = *found;
      std::lock_guard<std::mutex> lock(st->mu);
      if (st->sessions.size() < 64) st->sessions.emplace(request.session(), session);
    }
    {
      std::lock_guard<std::mutex> lock(st->mu);
      auto key = std::make_pair(session->id(), *client);
      if (st->presence.size() < 64 && !st->presence.contains(key)) {
        st->presence.emplace(
            key, core->streams().Enter(key.first, key.second, PresenceTable::Kind::kEdit));
      }
    }
    absl::StatusOr<ToolRequest> tool = ToToolRequest(request);
    if (!tool.ok()) {
      Complete(st, seq, ToolErrorResponse(request_id, tool.status()));
      return;
    }
    auto interrupter = std::make_shared<Interrupter>(
        MakeProgressSink(core, session->id(), request_id, request.tool()));
    interrupter->set_memory_budget(core->options().memory_budget);
    {
      std::lock_guard<std::mutex> lock(st->mu);
      st->running.emplace(seq, interrupter);
    }
    core->strands()
        .Get(session->id())
        ->Post([st, seq, request_id, fingerprint = FingerprintOf(request), session,
                tool = std::move(*tool), client = *std::move(client), interrupter] {
          v1::ToolResponse response;
          const absl::Status status = RunOncePerRequestId(
              st->core, *session, client, request_id, fingerprint, &response,
              [&](v1::ToolResponse* out) -> absl::Status {
                ToolRunInfo info;
                absl::StatusOr<ApplyResult> result = RunLimitedToolRequest(
                    st->core, session.get(), tool, client, interrupter.get(), st->deadline, &info);
                RecordToolOutcome(st->core, *session, tool.tool, client, request_id, result, info);
                if (!result.ok()) return result.status();
                FillToolResponse(*result, request_id, out);
                out->set_cached(info.scores_cached);
                return absl::OkStatus();
              });
          Complete(st, seq,
                   status.ok() ? std::move(response) : ToolErrorResponse(request_id, status));
        });
  }

  std::shared_ptr<EditState> state_;
  v1::ToolRequest request_;
  v1::ToolResponse response_;
};

}  // namespace

grpc::ServerBidiReactor<v1::ToolRequest, v1::ToolResponse>* NewEditReactor(
    ServiceCore* core, grpc::CallbackServerContext* context) {
  return new EditReactor(core, context);
}

}  // namespace scanclean::service
