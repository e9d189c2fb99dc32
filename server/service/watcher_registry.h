// WatcherRegistry: the open Watch streams by session, for progress events and shutdown.
#ifndef SCANCLEAN_SERVER_SERVICE_WATCHER_REGISTRY_H_
#define SCANCLEAN_SERVER_SERVICE_WATCHER_REGISTRY_H_

#include <cstddef>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "scanclean/v1/scanclean.pb.h"

namespace scanclean::service {

// What the registry needs of a watch stream. Both calls only queue: they never wait for the
// network.
class WatchTarget {
 public:
  virtual ~WatchTarget() = default;
  // Replaces any unsent progress event of the stream.
  virtual void OnProgress(const v1::ProgressEvent& event) = 0;
  // Replaces any unsent presence list of the stream.
  virtual void OnPresence(const v1::PresenceEvent& event) = 0;
  // Ends the stream with `status` after the write in flight.
  virtual void RequestFinish(const absl::Status& status) = 0;
};

// Holds weak references: a stream that ended drops out by itself (pruned as others register).
// Thread-safe.
class WatcherRegistry {
 public:
  // Registers `watcher` unless `session_id` already has `limit` live watchers (0: no limit);
  // false when refused. Check and registration are one step, so concurrent Watch calls never
  // pass the limit together.
  bool Add(std::string_view session_id, std::weak_ptr<WatchTarget> watcher, std::size_t limit = 0);
  // The live watchers of one session / of every session.
  std::vector<std::shared_ptr<WatchTarget>> OfSession(std::string_view session_id) const;
  std::vector<std::shared_ptr<WatchTarget>> All() const;
  std::size_t Count() const;

 private:
  mutable std::mutex mu_;
  std::map<std::string, std::vector<std::weak_ptr<WatchTarget>>, std::less<>> by_session_;
};

// Hands `event` to every live watcher of `session_id`.
void PublishProgress(const WatcherRegistry& registry, std::string_view session_id,
                     const v1::ProgressEvent& event);
// Hands `event` to every live watcher of `session_id`.
void PublishPresence(const WatcherRegistry& registry, std::string_view session_id,
                     const v1::PresenceEvent& event);
// Ends every open watch stream of `session_id` with `status`.
void FinishWatchersOf(const WatcherRegistry& registry, std::string_view session_id,
                      const absl::Status& status);
// Ends every open watch stream with `status`.
void FinishAllWatchers(const WatcherRegistry& registry, const absl::Status& status);

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_WATCHER_REGISTRY_H_
