#include "server/service/watcher_registry.h"

#include <algorithm>
#include <iterator>
#include <utility>

namespace scanclean::service {

bool WatcherRegistry::Add(std::string_view session_id, std::weak_ptr<WatchTarget> watcher,
                          std::size_t limit) {
  std::lock_guard<std::mutex> lock(mu_);
  for (auto it = by_session_.begin(); it != by_session_.end();) {
    std::erase_if(it->second, [](const std::weak_ptr<WatchTarget>& w) { return w.expired(); });
    it = it->second.empty() ? by_session_.erase(it) : std::next(it);
  }
  auto it = by_session_.find(session_id);
  if (limit != 0 && it != by_session_.end() && it->second.size() >= limit) return false;
  if (it == by_session_.end()) it = by_session_.emplace(std::string(session_id), 0).first;
  it->second.push_back(std::move(watcher));
  return true;
}

std::vector<std::shared_ptr<WatchTarget>> WatcherRegistry::OfSession(
    std::string_view session_id) const {
  std::vector<std::shared_ptr<WatchTarget>> out;
  std::lock_guard<std::mutex> lock(mu_);
  auto it = by_session_.find(session_id);
  if (it == by_session_.end()) return out;
  for (const auto& w : it->second) {
    if (auto s = w.lock()) out.push_back(std::move(s));
  }
  return out;
}

std::vector<std::shared_ptr<WatchTarget>> WatcherRegistry::All() const {
  std::vector<std::shared_ptr<WatchTarget>> out;
  std::lock_guard<std::mutex> lock(mu_);
  for (const auto& [id, watchers] : by_session_) {
    for (const auto& w : watchers) {
      if (auto s = w.lock()) out.push_back(std::move(s));
    }
  }
  return out;
}

std::size_t WatcherRegistry::Count() const {
  std::lock_guard<std::mutex> lock(mu_);
  std::size_t n = 0;
  for (const auto& [id, watchers] : by_session_) {
    for (const auto& w : watchers) n += w.expired() ? 0 : 1;
  }
  return n;
}

void PublishProgress(const WatcherRegistry& registry, std::string_view session_id,
                     const v1::ProgressEvent& event) {
  for (const auto& watcher : registry.OfSession(session_id)) watcher->OnProgress(event);
}

void PublishPresence(const WatcherRegistry& registry, std::string_view session_id,
                     const v1::PresenceEvent& event) {
  for (const auto& watcher : registry.OfSession(session_id)) watcher->OnPresence(event);
}

void FinishWatchersOf(const WatcherRegistry& registry, std::string_view session_id,
                      const absl::Status& status) {
  for (const auto& watcher : registry.OfSession(session_id)) watcher->RequestFinish(status);
}

void FinishAllWatchers(const WatcherRegistry& registry, const absl::Status& status) {
  for (const auto& watcher : registry.All()) watcher->RequestFinish(status);
}

}  // namespace scanclean::service
