// Unary calls whose work runs on a worker thread (or a session's strand).
#ifndef SCANCLEAN_SERVER_SERVICE_UNARY_H_
#define SCANCLEAN_SERVER_SERVICE_UNARY_H_

#include <grpcpp/grpcpp.h>

#include <memory>
#include <utility>

#include "absl/status/status.h"
#include "server/core/interrupter.h"
#include "server/service/service_core.h"
#include "server/service/status_map.h"

namespace scanclean::service {

// A unary reactor whose work can be cancelled by the client.
class CancellableUnary : public grpc::ServerUnaryReactor {
 public:
  explicit CancellableUnary(Interrupter::ProgressSink sink = {})
      : interrupter(std::make_shared<Interrupter>(std::move(sink))) {}
  const std::shared_ptr<Interrupter> interrupter;
  void OnCancel() override { interrupter->Cancel(); }
  void OnDone() override { delete this; }
};

// Runs `fn(interrupter)` -> absl::Status through `post` (a function that queues a task on an
// executor) and finishes the call with it; UNAVAILABLE at once while shutting down.
template <typename Post, typename Fn>
grpc::ServerUnaryReactor* RunUnary(ServiceCore* core, Post post, Fn fn,
                                   Interrupter::ProgressSink sink = {}) {
  auto* reactor = new CancellableUnary(std::move(sink));
  reactor->interrupter->set_memory_budget(core->options().memory_budget);
  if (absl::Status s = core->CheckAccepting(); !s.ok()) {
    reactor->Finish(ToGrpcStatus(s));
    return reactor;
  }
  post([reactor, fn = std::move(fn)]() mutable {
    const absl::Status status = fn(reactor->interrupter.get());
    reactor->Finish(ToGrpcStatus(status));
  });
  return reactor;
}

// Finishes a unary call on the calling (gRPC) thread.
inline grpc::ServerUnaryReactor* FinishNow(grpc::CallbackServerContext* context,
                                           const absl::Status& status) {
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  reactor->Finish(ToGrpcStatus(status));
  return reactor;
}

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_UNARY_H_
