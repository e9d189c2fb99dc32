// PresenceBoard: who is on each session and where their brush is (UpdatePresence), for the
// PresenceEvents the watch streams relay.
#ifndef SCANCLEAN_SERVER_SERVICE_PRESENCE_H_
#define SCANCLEAN_SERVER_SERVICE_PRESENCE_H_

#include <chrono>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>

#include "absl/status/statusor.h"
#include "scanclean/v1/scanclean.pb.h"

namespace scanclean::service {

// Labels longer than this are refused.
inline constexpr std::size_t kMaxPresenceLabelBytes = 64;

// Thread-safe.
class PresenceBoard {
 public:
  using Clock = std::chrono::steady_clock;

  // Updates of one client closer together than `min_interval` are refused; a client is
  // forgotten `timeout` after its last update.
  PresenceBoard(Clock::duration min_interval, Clock::duration timeout)
      : min_interval_(min_interval), timeout_(timeout) {}

  // Records `client`'s update on `session_id` at `now` (`leave`: drops it) and returns the
  // session's list after it. RESOURCE_EXHAUSTED when the client's previous update is less than
  // the minimum interval old (a leave always passes).
  absl::StatusOr<v1::PresenceEvent> Update(std::string_view session_id, const std::string& client,
                                           const std::string& label,
                                           const std::optional<v1::Brush>& brush, bool leave,
                                           Clock::time_point now);
  // The session's list at `now` (clients past the timeout dropped), sorted by client.
  v1::PresenceEvent List(std::string_view session_id, Clock::time_point now);
  // Forgets a deleted session.
  void Forget(std::string_view session_id);

 private:
  struct Entry {
    std::string label;
    std::optional<v1::Brush> brush;
    Clock::time_point updated;
  };
  using Clients = std::map<std::string, Entry>;
  v1::PresenceEvent ListLocked(Clients& clients, Clock::time_point now);

  const Clock::duration min_interval_;
  const Clock::duration timeout_;
  std::mutex mu_;
  std::map<std::string, Clients, std::less<>> sessions_;
};

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_PRESENCE_H_
