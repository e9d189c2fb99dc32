// Who is on each session: PresenceTable counts the clients' open Watch and Edit streams (for
// GetSession's SessionInfo.presence), PresenceBoard holds what clients say of themselves and
// where their brush is (UpdatePresence), for the PresenceEvents the watch streams relay.
#ifndef SCANCLEAN_SERVER_SERVICE_PRESENCE_H_
#define SCANCLEAN_SERVER_SERVICE_PRESENCE_H_

#include <chrono>
#include <cstddef>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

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

struct PresenceCount {
  std::string client;  // the identity or IDENTITY/LABEL (peer address without authentication)
  std::size_t watch_streams = 0;
  std::size_t edit_streams = 0;
};

// Counts open streams per (session, client). Thread-safe.
class PresenceTable {
 public:
  enum class Kind { kWatch, kEdit };

  // Held for as long as the stream is open; leaving (destruction or Reset) decrements.
  class Entry {
   public:
    Entry() = default;
    Entry(Entry&& other) noexcept { *this = std::move(other); }
    Entry& operator=(Entry&& other) noexcept;
    Entry(const Entry&) = delete;
    Entry& operator=(const Entry&) = delete;
    ~Entry() { Reset(); }
    void Reset();

   private:
    friend class PresenceTable;
    PresenceTable* table_ = nullptr;
    std::string session_id_;
    std::string client_;
    Kind kind_ = Kind::kWatch;
  };

  Entry Enter(std::string session_id, std::string client, Kind kind);
  // The clients on `session_id`, by client name.
  std::vector<PresenceCount> Of(std::string_view session_id) const;

 private:
  void Leave(const std::string& session_id, const std::string& client, Kind kind);

  mutable std::mutex mu_;
  // session id -> client -> (watch streams, edit streams)
  std::map<std::string, std::map<std::string, std::pair<std::size_t, std::size_t>>, std::less<>>
      sessions_;
};

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_PRESENCE_H_
