// Replica: a client-side copy of a session's points kept current by a Watch stream.
#ifndef SCANCLEAN_CLIENT_LIB_REPLICA_H_
#define SCANCLEAN_CLIENT_LIB_REPLICA_H_

#include <cstdint>
#include <optional>

#include "absl/status/status.h"
#include "server/core/point_set.h"

namespace scanclean::v1 {
class WatchEvent;
}  // namespace scanclean::v1

namespace scanclean::client {

// Applies the events of one Watch stream in order: a snapshot (begin, chunks, end) replaces
// the points; each delta must carry the next version and goes through ApplyDelta; a resync
// discards any partial snapshot and waits for the next one. Not thread-safe.
class Replica {
 public:
  // Errors (out-of-order versions, malformed chunks) leave the replica not ready(); the caller
  // should restart the watch from version 0.
  absl::Status Apply(const scanclean::v1::WatchEvent& event);

  // A complete snapshot has been received and every delta since applied.
  bool ready() const { return ready_; }
  // Version of points(); meaningful when ready().
  std::uint64_t version() const { return version_; }
  // True when the replica is ready and at exactly `version`.
  bool Matches(std::uint64_t version) const { return ready_ && version_ == version; }
  const PointSet& points() const { return points_; }

  std::uint64_t snapshots() const { return snapshots_; }
  std::uint64_t resyncs() const { return resyncs_; }
  std::uint64_t deltas() const { return deltas_; }

 private:
  PointSet points_;
  std::uint64_t version_ = 0;
  bool ready_ = false;
  // Snapshot being received.
  std::optional<PointSet> incoming_;
  std::uint64_t incoming_version_ = 0;
  std::uint64_t incoming_expected_ = 0;
  std::uint64_t snapshots_ = 0;
  std::uint64_t resyncs_ = 0;
  std::uint64_t deltas_ = 0;
};

}  // namespace scanclean::client

#endif  // SCANCLEAN_CLIENT_LIB_REPLICA_H_
