#include "server/service/request_window.h"

#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/io/zero_copy_stream_impl_lite.h>

#include <algorithm>
#include <functional>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/core/log_text.h"

namespace scanclean::service {

std::uint64_t FingerprintOf(const v1::ToolRequest& request) {
  v1::ToolRequest what = request;
  what.clear_session();
  what.clear_client();
  what.clear_request_id();
  // Deterministic: the params map serialises in key order.
  std::string bytes;
  {
    google::protobuf::io::StringOutputStream out(&bytes);
    google::protobuf::io::CodedOutputStream coded(&out);
    coded.SetSerializationDeterministic(true);
    what.SerializeToCodedStream(&coded);
  }
  return std::hash<std::string>{}(absl::StrCat("tool:", bytes));
}

std::uint64_t FingerprintOfUndo(bool redo) {
  return std::hash<std::string_view>{}(redo ? "redo" : "undo");
}

absl::StatusOr<std::optional<v1::ToolResponse>> RequestWindow::Find(std::string_view session_id,
                                                                    std::string_view client,
                                                                    std::uint64_t request_id,
                                                                    std::uint64_t fingerprint) {
  if (request_id == 0) return std::optional<v1::ToolResponse>();
  std::lock_guard<std::mutex> lock(mu_);
  auto session = sessions_.find(session_id);
  if (session == sessions_.end()) return std::optional<v1::ToolResponse>();
  auto c = session->second.find(client);
  if (c == session->second.end()) return std::optional<v1::ToolResponse>();
  c->second.last_used = ++tick_;
  auto answer = c->second.answers.find(request_id);
  if (answer == c->second.answers.end()) return std::optional<v1::ToolResponse>();
  if (answer->second.fingerprint != fingerprint) {
    return absl::InvalidArgumentError(absl::StrCat(
        "request_id: ", request_id, " was already used by client '", LogSafe(client),
        "' on this session for a different request (ids are kept for the client's last ",
        per_client_, " requests); use a new id for a new request"));
  }
  v1::ToolResponse response = answer->second.response;
  response.set_replayed(true);
  return std::optional<v1::ToolResponse>(std::move(response));
}

void RequestWindow::Record(std::string_view session_id, std::string_view client,
                           std::uint64_t request_id, std::uint64_t fingerprint,
                           const v1::ToolResponse& response) {
  if (request_id == 0 || per_client_ == 0 || clients_per_session_ == 0) return;
  std::lock_guard<std::mutex> lock(mu_);
  Clients& clients = sessions_[std::string(session_id)];
  auto c = clients.find(client);
  if (c == clients.end()) {
    if (clients.size() >= clients_per_session_) {
      auto oldest = std::min_element(
          clients.begin(), clients.end(),
          [](const auto& a, const auto& b) { return a.second.last_used < b.second.last_used; });
      clients.erase(oldest);
    }
    c = clients.emplace(std::string(client), Client{}).first;
  }
  Client& entry = c->second;
  entry.last_used = ++tick_;
  auto [it, inserted] = entry.answers.insert_or_assign(request_id, Answer{fingerprint, response});
  if (inserted) entry.order.push_back(request_id);
  while (entry.order.size() > per_client_) {
    entry.answers.erase(entry.order.front());
    entry.order.pop_front();
  }
}

void RequestWindow::Forget(std::string_view session_id) {
  std::lock_guard<std::mutex> lock(mu_);
  if (auto it = sessions_.find(session_id); it != sessions_.end()) sessions_.erase(it);
}

}  // namespace scanclean::service
