// The on-disk layout shared by the store's files: table definitions, packed values (schema,
// bounds, snapshot meta), and how damage is reported.
#ifndef SCANCLEAN_SERVER_SESSION_STORE_FORMAT_H_
#define SCANCLEAN_SERVER_SESSION_STORE_FORMAT_H_

#include <Eigen/Geometry>
#include <cstdint>
#include <map>
#include <string>
#include <string_view>

#include "absl/status/status.h"
#include "server/core/point_snapshot.h"
#include "server/session/delta_codec.h"
#include "server/session/session.h"

namespace scanclean::store {

// Layout of a session file (meta.layout) and of the catalog (store_meta 'layout').
inline constexpr int kSessionLayout = 2;
inline constexpr int kCatalogLayout = 2;

// The tables of a session file.
extern const char* const kSessionTables;

std::string EncodeSchema(const SessionSummary& s);
bool DecodeSchema(ByteReader& reader, SessionSummary* s);
std::string EncodeBounds(const Eigen::AlignedBox3d& box);
bool DecodeBounds(std::string_view bytes, Eigen::AlignedBox3d* box);

// The snapshot's meta row: origin, schema, id counter, live count, metadata.
std::string EncodeSnapshotMeta(const PointSnapshot& points);
struct SnapshotMeta {
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  SessionSummary schema;  // schema fields only
  std::uint32_t next_id = 0;
  std::uint64_t count = 0;
  std::map<std::string, std::string> metadata;
};
bool DecodeSnapshotMeta(std::string_view bytes, SnapshotMeta* out);

// DataLoss "session 'id' is damaged: what".
absl::Status Damaged(std::string_view session_id, std::string_view what);

std::int64_t NowUnixMs();

}  // namespace scanclean::store

#endif  // SCANCLEAN_SERVER_SESSION_STORE_FORMAT_H_
