#include "server/session/store_format.h"

#include <chrono>

#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"

namespace scanclean::store {
namespace {

// Schema flags stored in the meta row and the snapshot meta row.
enum SchemaFlags : std::uint8_t { kNormals = 1, kColors = 2, kRadii = 4 };

}  // namespace

const char* const kSessionTables = R"sql(
CREATE TABLE IF NOT EXISTS meta(
  key INTEGER PRIMARY KEY CHECK (key = 0),
  layout INTEGER NOT NULL,
  id TEXT NOT NULL,
  name TEXT NOT NULL,
  created_unix_ms INTEGER NOT NULL,
  version INTEGER NOT NULL,
  points INTEGER NOT NULL,
  bounds BLOB NOT NULL,
  schema BLOB NOT NULL,
  undo_depth INTEGER NOT NULL,
  redo_depth INTEGER NOT NULL,
  snapshot_version INTEGER NOT NULL,
  snapshot_generation INTEGER NOT NULL,
  journal_count INTEGER NOT NULL,
  journal_bytes INTEGER NOT NULL,
  clean_close INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS snapshots(
  generation INTEGER NOT NULL,
  version INTEGER NOT NULL,
  column_name TEXT NOT NULL,
  chunk INTEGER NOT NULL,
  data BLOB NOT NULL,
  checksum INTEGER NOT NULL,
  PRIMARY KEY(generation, column_name, chunk));
CREATE TABLE IF NOT EXISTS journal(
  version INTEGER PRIMARY KEY,
  tool TEXT NOT NULL,
  client TEXT NOT NULL,
  stack INTEGER NOT NULL,
  data BLOB NOT NULL,
  checksum INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS selections(
  client TEXT PRIMARY KEY,
  ids BLOB NOT NULL,
  checksum INTEGER NOT NULL);
)sql";

std::string EncodeSchema(const SessionSummary& s) {
  std::string out;
  const std::uint8_t flags =
      (s.has_normals ? kNormals : 0) | (s.has_colors ? kColors : 0) | (s.has_radii ? kRadii : 0);
  AppendValue(flags, &out);
  AppendValue(static_cast<std::uint32_t>(s.attributes.size()), &out);
  for (const AttributeSpec& a : s.attributes) {
    AppendString(a.name, &out);
    AppendValue(static_cast<std::uint8_t>(a.type), &out);
  }
  return out;
}

bool DecodeSchema(ByteReader& reader, SessionSummary* s) {
  std::uint8_t flags = 0;
  std::uint32_t count = 0;
  if (!reader.ReadValue(&flags) || !reader.ReadValue(&count) || count > 4096) return false;
  s->has_normals = flags & kNormals;
  s->has_colors = flags & kColors;
  s->has_radii = flags & kRadii;
  s->attributes.clear();
  for (std::uint32_t i = 0; i < count; ++i) {
    AttributeSpec spec;
    std::uint8_t type = 0;
    if (!reader.ReadString(&spec.name) || !reader.ReadValue(&type) ||
        type > static_cast<std::uint8_t>(ScalarType::kFloat64)) {
      return false;
    }
    spec.type = static_cast<ScalarType>(type);
    s->attributes.push_back(std::move(spec));
  }
  return true;
}

std::string EncodeBounds(const Eigen::AlignedBox3d& box) {
  std::string out;
  AppendBytes(box.min().data(), 3 * sizeof(double), &out);
  AppendBytes(box.max().data(), 3 * sizeof(double), &out);
  return out;
}

bool DecodeBounds(std::string_view bytes, Eigen::AlignedBox3d* box) {
  ByteReader reader(bytes);
  Eigen::Vector3d lo;
  Eigen::Vector3d hi;
  if (!reader.Read(lo.data(), 3 * sizeof(double)) || !reader.Read(hi.data(), 3 * sizeof(double))) {
    return false;
  }
  *box = Eigen::AlignedBox3d(lo, hi);
  return true;
}

std::string EncodeSnapshotMeta(const PointSnapshot& points) {
  SessionSummary schema;
  schema.has_normals = points.has_normals();
  schema.has_colors = points.has_colors();
  schema.has_radii = points.has_radii();
  schema.attributes = points.attributes();
  std::string meta;
  AppendBytes(points.origin().data(), 3 * sizeof(double), &meta);
  meta += EncodeSchema(schema);
  AppendValue(static_cast<std::uint32_t>(points.next_id()), &meta);
  AppendValue(static_cast<std::uint64_t>(points.size()), &meta);
  AppendValue(static_cast<std::uint32_t>(points.metadata().size()), &meta);
  for (const auto& [key, value] : points.metadata()) {
    AppendString(key, &meta);
    AppendString(value, &meta);
  }
  return meta;
}

bool DecodeSnapshotMeta(std::string_view bytes, SnapshotMeta* out) {
  ByteReader meta(bytes);
  std::uint32_t metadata_count = 0;
  if (!meta.Read(out->origin.data(), 3 * sizeof(double)) || !DecodeSchema(meta, &out->schema) ||
      !meta.ReadValue(&out->next_id) || !meta.ReadValue(&out->count) ||
      !meta.ReadValue(&metadata_count)) {
    return false;
  }
  for (std::uint32_t i = 0; i < metadata_count; ++i) {
    std::string key;
    std::string value;
    if (!meta.ReadString(&key) || !meta.ReadString(&value)) return false;
    out->metadata[key] = value;
  }
  return true;
}

absl::Status Damaged(std::string_view session_id, std::string_view what) {
  return absl::DataLossError(
      absl::StrCat("session '", AbslView(session_id), "' is damaged: ", AbslView(what)));
}

std::int64_t NowUnixMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

}  // namespace scanclean::store
