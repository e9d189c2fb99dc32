// A bidirectional Edit stream: tool requests written as they come (a brush stroke), answered
// by the server in order.
#ifndef SCANCLEAN_CLIENT_LIB_EDIT_STREAM_H_
#define SCANCLEAN_CLIENT_LIB_EDIT_STREAM_H_

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "client/lib/session_handle.h"
#include "scanclean/v1/scanclean.grpc.pb.h"

namespace scanclean::client {

// The counts of a ToolResponse (its error fields are not looked at).
ToolResult FromToolResponse(const v1::ToolResponse& response);

// One Edit stream of a session. Send writes a request and returns without waiting for its
// answer; a reader thread collects the answers, so that a stroke's requests follow each other
// at the pace of the pointer, not of the server. Send is for one thread at a time.
class EditStream {
 public:
  // Request ids count up from `first_request_id` (progress events on the session's watch
  // streams carry them: a client that follows its progress picks ids no other client uses).
  // The server answers a request whose id the same client used lately on the session from
  // its record, or refuses it when it differs (docs/api.md, "Retries"), so ids must not repeat
  // across a client's streams: 0 (the default) starts at a random id.
  explicit EditStream(const SessionHandle& session, std::uint64_t first_request_id = 0);
  // Closes the writing side and waits for the server to answer what was sent.
  ~EditStream();
  EditStream(const EditStream&) = delete;
  EditStream& operator=(const EditStream&) = delete;

  // Writes one request; returns its request id (the first id, +1, ... in sending order).
  // UNAVAILABLE when the stream has broken.
  absl::StatusOr<std::uint64_t> Send(const std::string& tool, const SessionHandle::Params& params,
                                     const Scope& scope);
  // Until every request sent so far has its answer (or `timeout`): the results in sending
  // order, or the status of the first request that failed, naming its request id.
  absl::StatusOr<std::vector<ToolResult>> WaitAll(std::chrono::milliseconds timeout);
  // Cancels the stream: the server stops the running request (CANCELLED) and runs no more.
  void Cancel();
  // Requests sent and answers received so far, and the session version after the latest
  // answer (0 before any).
  std::uint64_t sent() const;
  std::uint64_t answered() const;
  // The server ended the stream (after a Cancel, or on a failure of the call itself).
  bool ended() const;
  std::uint64_t latest_version() const;

 private:
  void Read();

  std::string session_;
  std::string client_;
  grpc::ClientContext context_;
  std::unique_ptr<grpc::ClientReaderWriter<v1::ToolRequest, v1::ToolResponse>> stream_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::vector<v1::ToolResponse> answers_;
  std::uint64_t first_id_;
  std::uint64_t sent_ = 0;
  bool read_ended_ = false;
  bool writes_done_ = false;
  std::thread reader_;
};

}  // namespace scanclean::client

#endif  // SCANCLEAN_CLIENT_LIB_EDIT_STREAM_H_
