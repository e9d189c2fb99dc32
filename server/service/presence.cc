#include "server/service/presence.h"

#include "absl/strings/str_cat.h"

namespace scanclean::service {

absl::StatusOr<v1::PresenceEvent> PresenceBoard::Update(std::string_view session_id,
                                                        const std::string& client,
                                                        const std::string& label,
                                                        const std::optional<v1::Brush>& brush,
                                                        bool leave, Clock::time_point now) {
  std::lock_guard<std::mutex> lock(mu_);
  auto session = sessions_.find(session_id);
  if (session == sessions_.end()) {
    session = sessions_.emplace(std::string(session_id), Clients{}).first;
  }
  Clients& clients = session->second;
  auto it = clients.find(client);
  if (leave) {
    if (it != clients.end()) clients.erase(it);
  } else {
    if (it != clients.end() && now - it->second.updated < min_interval_) {
      return absl::ResourceExhaustedError(absl::StrCat(
          "presence: client '", client, "' updates at most every ",
          std::chrono::duration_cast<std::chrono::milliseconds>(min_interval_).count(), " ms"));
    }
    clients[client] = Entry{label, brush, now};
  }
  v1::PresenceEvent event = ListLocked(clients, now);
  if (clients.empty()) sessions_.erase(session);
  return event;
}

v1::PresenceEvent PresenceBoard::List(std::string_view session_id, Clock::time_point now) {
  std::lock_guard<std::mutex> lock(mu_);
  auto session = sessions_.find(session_id);
  if (session == sessions_.end()) return {};
  v1::PresenceEvent event = ListLocked(session->second, now);
  if (session->second.empty()) sessions_.erase(session);
  return event;
}

void PresenceBoard::Forget(std::string_view session_id) {
  std::lock_guard<std::mutex> lock(mu_);
  if (auto it = sessions_.find(session_id); it != sessions_.end()) sessions_.erase(it);
}

v1::PresenceEvent PresenceBoard::ListLocked(Clients& clients, Clock::time_point now) {
  v1::PresenceEvent event;
  for (auto it = clients.begin(); it != clients.end();) {
    if (now - it->second.updated > timeout_) {
      it = clients.erase(it);
      continue;
    }
    v1::ClientPresence* p = event.add_clients();
    p->set_client(it->first);
    p->set_label(it->second.label);
    if (it->second.brush.has_value()) *p->mutable_brush() = *it->second.brush;
    p->set_age_ms(std::chrono::duration<double, std::milli>(now - it->second.updated).count());
    ++it;
  }
  return event;
}

PresenceTable::Entry& PresenceTable::Entry::operator=(Entry&& other) noexcept {
  if (this != &other) {
    Reset();
    table_ = other.table_;
    session_id_ = std::move(other.session_id_);
    client_ = std::move(other.client_);
    kind_ = other.kind_;
    other.table_ = nullptr;
  }
  return *this;
}

void PresenceTable::Entry::Reset() {
  if (table_ == nullptr) return;
  table_->Leave(session_id_, client_, kind_);
  table_ = nullptr;
}

PresenceTable::Entry PresenceTable::Enter(std::string session_id, std::string client, Kind kind) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    auto& counts = sessions_[session_id][client];
    ++(kind == Kind::kWatch ? counts.first : counts.second);
  }
  Entry entry;
  entry.table_ = this;
  entry.session_id_ = std::move(session_id);
  entry.client_ = std::move(client);
  entry.kind_ = kind;
  return entry;
}

void PresenceTable::Leave(const std::string& session_id, const std::string& client, Kind kind) {
  std::lock_guard<std::mutex> lock(mu_);
  auto session = sessions_.find(session_id);
  if (session == sessions_.end()) return;
  auto it = session->second.find(client);
  if (it == session->second.end()) return;
  auto& counts = it->second;
  std::size_t& n = kind == Kind::kWatch ? counts.first : counts.second;
  if (n > 0) --n;
  if (counts.first == 0 && counts.second == 0) session->second.erase(it);
  if (session->second.empty()) sessions_.erase(session);
}

std::vector<PresenceCount> PresenceTable::Of(std::string_view session_id) const {
  std::vector<PresenceCount> out;
  std::lock_guard<std::mutex> lock(mu_);
  auto session = sessions_.find(session_id);
  if (session == sessions_.end()) return out;
  for (const auto& [client, counts] : session->second) {
    out.push_back({client, counts.first, counts.second});
  }
  return out;
}

}  // namespace scanclean::service
