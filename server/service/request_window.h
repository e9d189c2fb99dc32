// RequestWindow: the answers of recent edit requests by (session, client, request_id), so that
// a retried Apply, Edit request, Undo or Redo whose answer was lost is answered again instead
// of being applied twice (docs/api.md, "Retries").
#ifndef SCANCLEAN_SERVER_SERVICE_REQUEST_WINDOW_H_
#define SCANCLEAN_SERVER_SERVICE_REQUEST_WINDOW_H_

#include <cstddef>
#include <cstdint>
#include <deque>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>

#include "absl/status/statusor.h"
#include "scanclean/v1/scanclean.pb.h"

namespace scanclean::service {

// What a request asks for, without who asks, on which session (by id or name) and under which
// id: equal for a retry, different (but for a 64-bit hash collision) for another request.
std::uint64_t FingerprintOf(const v1::ToolRequest& request);
std::uint64_t FingerprintOfUndo(bool redo);

// Keeps, per session and client, the answers of the last `per_client` committed requests with
// a non-zero request_id, for at most `clients_per_session` clients per session (the client
// heard from least recently is forgotten first). In memory only: a restarted server has
// forgotten them. Thread-safe; a session's strand runs Find, the request and Record one
// request at a time, so that a retry arriving while the first runs sees its answer.
class RequestWindow {
 public:
  RequestWindow(std::size_t per_client, std::size_t clients_per_session)
      : per_client_(per_client), clients_per_session_(clients_per_session) {}

  // The recorded answer of `request_id` from `client` on `session_id` (with `replayed` set),
  // nullopt when there is none (request_id 0 never has one), or INVALID_ARGUMENT when the id
  // was recorded for a request with another fingerprint.
  absl::StatusOr<std::optional<v1::ToolResponse>> Find(std::string_view session_id,
                                                       std::string_view client,
                                                       std::uint64_t request_id,
                                                       std::uint64_t fingerprint);
  // Records the answer of a committed request (nothing for request_id 0).
  void Record(std::string_view session_id, std::string_view client, std::uint64_t request_id,
              std::uint64_t fingerprint, const v1::ToolResponse& response);
  // Forgets a deleted session.
  void Forget(std::string_view session_id);

 private:
  struct Answer {
    std::uint64_t fingerprint = 0;
    v1::ToolResponse response;
  };
  struct Client {
    std::map<std::uint64_t, Answer> answers;  // by request_id
    std::deque<std::uint64_t> order;          // request ids, oldest first
    std::uint64_t last_used = 0;              // tick of the last Find or Record
  };
  using Clients = std::map<std::string, Client, std::less<>>;

  const std::size_t per_client_;
  const std::size_t clients_per_session_;
  std::mutex mu_;
  std::uint64_t tick_ = 0;
  std::map<std::string, Clients, std::less<>> sessions_;
};

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_REQUEST_WINDOW_H_
