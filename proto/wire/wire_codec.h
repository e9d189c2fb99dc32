// Conversion between the wire messages of scanclean.v1 and the core types: brushes, schemas,
// point chunks (packed little-endian arrays) and deltas. Shared by the service and clients.
#ifndef SCANCLEAN_PROTO_WIRE_WIRE_CODEC_H_
#define SCANCLEAN_PROTO_WIRE_WIRE_CODEC_H_

#include <cstddef>
#include <cstdint>
#include <span>
#include <string_view>

#include "absl/status/statusor.h"
#include "scanclean/v1/scanclean.pb.h"
#include "server/core/brush.h"
#include "server/core/edit.h"
#include "server/core/io/point_file.h"
#include "server/core/options.h"
#include "server/core/point_set.h"
#include "server/core/point_snapshot.h"
#include "server/core/types.h"

namespace scanclean::wire {

namespace v1 = ::scanclean::v1;

// --- Enums ---------------------------------------------------------------------------------
v1::ScalarType ToProto(ScalarType type);
// InvalidArgument naming `field` for UNSPECIFIED or unknown values.
absl::StatusOr<ScalarType> FromProto(v1::ScalarType type, std::string_view field);

v1::FileFormat ToProto(PointFormat format);
// UNSPECIFIED maps to kUnknown (the caller decides from a file name).
absl::StatusOr<PointFormat> FromProto(v1::FileFormat format, std::string_view field);

// A writer's report (LAS scale and offset) and back.
void ToProto(const WriteReport& report, v1::FileSummary* out);
WriteReport FromProto(const v1::FileSummary& summary);

// --- Geometry ------------------------------------------------------------------------------
void ToProto(const Brush& brush, v1::Brush* out);
// Validates the brush; errors are InvalidArgument naming `field` (e.g. "scope.brush").
absl::StatusOr<Brush> FromProto(const v1::Brush& brush, std::string_view field);

// --- Tool descriptions ---------------------------------------------------------------------
void ToProto(const OptionInfo& info, v1::ToolParam* out);
OptionInfo FromProto(const v1::ToolParam& param);

void FillSchema(const PointSet& set, v1::Schema* out);
void FillSchema(const PointSnapshot& set, v1::Schema* out);
// An empty set with the schema's origin, columns and attributes.
absl::StatusOr<PointSet> SetFromSchema(const v1::Schema& schema, std::string_view field);

// --- Point chunks --------------------------------------------------------------------------
// Which arrays a chunk must carry.
struct ChunkLayout {
  bool normals = false;
  bool colors = false;
  bool radii = false;
  std::size_t attributes = 0;
  bool ids_only = false;  // removals: ids and nothing else
};
ChunkLayout LayoutOf(const PointSet& set);

// Bytes one point takes on the wire under `layout`.
std::size_t BytesPerPoint(const ChunkLayout& layout);

// Packs a whole batch (ids and every non-empty column, or ids only).
void PackBatch(const PointBatch& batch, bool ids_only, v1::PointChunk* out);
// Packs the live points among `slots` of `set` (tombstoned slots are skipped).
void PackSlots(const PointSet& set, std::span<const Slot> slots, v1::PointChunk* out);
// Packs the live points in slots [begin, end).
void PackSlotRange(const PointSet& set, Slot begin, Slot end, v1::PointChunk* out);
// The same over a snapshot's slots [begin, end).
void PackSnapshotRange(const PointSnapshot& snapshot, Slot begin, Slot end, v1::PointChunk* out);

// Checks every array's length against `count` and `layout` and unpacks. Errors are
// InvalidArgument naming `field` and the array.
absl::StatusOr<PointBatch> UnpackChunk(const v1::PointChunk& chunk, const ChunkLayout& layout,
                                       std::string_view field);

// --- Deltas --------------------------------------------------------------------------------
void PackDelta(const Delta& delta, v1::DeltaEvent* out);
// The delta (without old values: changed_before stays empty and removed carries ids only) that
// a replica holding `target` at version event.version() - 1 applies with ApplyDelta.
absl::StatusOr<Delta> UnpackDelta(const v1::DeltaEvent& event, const PointSet& target);

// Approximate bytes a delta occupies in memory (for queue bounds).
std::size_t DeltaBytes(const Delta& delta);

}  // namespace scanclean::wire

#endif  // SCANCLEAN_PROTO_WIRE_WIRE_CODEC_H_
