#include "proto/wire/wire_codec.h"

#include <bit>
#include <cmath>
#include <cstring>
#include <string>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"

namespace scanclean::wire {

// The arrays are memcpy'd to and from the little-endian wire layout.
static_assert(std::endian::native == std::endian::little,
              "the point chunk codec assumes a little-endian host");

namespace {

absl::Status FieldError(std::string_view field, std::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat(AbslView(field), ": ", AbslView(what)));
}

absl::Status FieldError(std::string_view field, absl::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat(AbslView(field), ": ", what));
}

absl::Status FieldError(std::string_view field, const std::string& what) {
  return FieldError(field, std::string_view(what));
}

absl::Status FieldError(std::string_view field, const char* what) {
  return FieldError(field, std::string_view(what));
}

template <typename T>
void AppendRaw(const T* data, std::size_t n, std::string* out) {
  out->append(reinterpret_cast<const char*>(data), n * sizeof(T));
}

template <typename T>
void PutRaw(const std::vector<T>& values, std::string* out) {
  out->clear();
  AppendRaw(values.data(), values.size(), out);
}

// Unpacks `bytes` into `out` (n values of sizeof(T) bytes each); InvalidArgument on a size
// mismatch.
template <typename T>
absl::Status GetRaw(const std::string& bytes, std::size_t n, std::string_view field,
                    std::string_view array, std::vector<T>* out) {
  if (bytes.size() != n * sizeof(T)) {
    return FieldError(field,
                      absl::StrCat(AbslView(array), " holds ", bytes.size(), " bytes, expected ",
                                   n * sizeof(T), " for ", n, " points"));
  }
  out->resize(n);
  if (n > 0) std::memcpy(static_cast<void*>(out->data()), bytes.data(), bytes.size());
  return absl::OkStatus();
}

void ColumnsToProto(unsigned bits, google::protobuf::RepeatedField<int>* out) {
  if (bits & kNormalColumn) out->Add(v1::COLUMN_NORMALS);
  if (bits & kColorColumn) out->Add(v1::COLUMN_COLORS);
  if (bits & kRadiusColumn) out->Add(v1::COLUMN_RADII);
}

absl::StatusOr<unsigned> ColumnsFromProto(const google::protobuf::RepeatedField<int>& columns,
                                          std::string_view field) {
  unsigned bits = 0;
  for (int c : columns) {
    switch (c) {
      case v1::COLUMN_NORMALS:
        bits |= kNormalColumn;
        break;
      case v1::COLUMN_COLORS:
        bits |= kColorColumn;
        break;
      case v1::COLUMN_RADII:
        bits |= kRadiusColumn;
        break;
      default:
        return FieldError(field, absl::StrCat("unknown column ", c));
    }
  }
  return bits;
}

}  // namespace

v1::ScalarType ToProto(ScalarType type) {
  switch (type) {
    case ScalarType::kInt8:
      return v1::SCALAR_TYPE_INT8;
    case ScalarType::kUInt8:
      return v1::SCALAR_TYPE_UINT8;
    case ScalarType::kInt16:
      return v1::SCALAR_TYPE_INT16;
    case ScalarType::kUInt16:
      return v1::SCALAR_TYPE_UINT16;
    case ScalarType::kInt32:
      return v1::SCALAR_TYPE_INT32;
    case ScalarType::kUInt32:
      return v1::SCALAR_TYPE_UINT32;
    case ScalarType::kInt64:
      return v1::SCALAR_TYPE_INT64;
    case ScalarType::kUInt64:
      return v1::SCALAR_TYPE_UINT64;
    case ScalarType::kFloat32:
      return v1::SCALAR_TYPE_FLOAT32;
    case ScalarType::kFloat64:
      return v1::SCALAR_TYPE_FLOAT64;
  }
  return v1::SCALAR_TYPE_UNSPECIFIED;
}

absl::StatusOr<ScalarType> FromProto(v1::ScalarType type, std::string_view field) {
  switch (type) {
    case v1::SCALAR_TYPE_INT8:
      return ScalarType::kInt8;
    case v1::SCALAR_TYPE_UINT8:
      return ScalarType::kUInt8;
    case v1::SCALAR_TYPE_INT16:
      return ScalarType::kInt16;
    case v1::SCALAR_TYPE_UINT16:
      return ScalarType::kUInt16;
    case v1::SCALAR_TYPE_INT32:
      return ScalarType::kInt32;
    case v1::SCALAR_TYPE_UINT32:
      return ScalarType::kUInt32;
    case v1::SCALAR_TYPE_INT64:
      return ScalarType::kInt64;
    case v1::SCALAR_TYPE_UINT64:
      return ScalarType::kUInt64;
    case v1::SCALAR_TYPE_FLOAT32:
      return ScalarType::kFloat32;
    case v1::SCALAR_TYPE_FLOAT64:
      return ScalarType::kFloat64;
    default:
      break;
  }
  return FieldError(field, absl::StrCat("unknown scalar type ", static_cast<int>(type)));
}

void ToProto(const WriteReport& report, v1::FileSummary* out) {
  out->set_format_detail(report.format_detail);
  if (!report.las.has_value()) return;
  v1::LasQuantization* las = out->mutable_las();
  const auto vec = [](const Eigen::Vector3d& v, v1::Vec3* to) {
    to->set_x(v.x());
    to->set_y(v.y());
    to->set_z(v.z());
  };
  vec(report.las->scale, las->mutable_scale());
  vec(report.las->offset, las->mutable_offset());
  las->set_from_source(report.las->from_source);
  las->set_merged_positions(report.las->merged_positions);
}

WriteReport FromProto(const v1::FileSummary& summary) {
  WriteReport report;
  report.format_detail = summary.format_detail();
  if (summary.has_las()) {
    const auto vec = [](const v1::Vec3& v) { return Eigen::Vector3d(v.x(), v.y(), v.z()); };
    LasQuantization las;
    las.scale = vec(summary.las().scale());
    las.offset = vec(summary.las().offset());
    las.from_source = summary.las().from_source();
    las.merged_positions = summary.las().merged_positions();
    report.las = las;
  }
  return report;
}

v1::FileFormat ToProto(PointFormat format) {
  switch (format) {
    case PointFormat::kPly:
      return v1::FILE_FORMAT_PLY;
    case PointFormat::kPcd:
      return v1::FILE_FORMAT_PCD;
    case PointFormat::kLas:
      return v1::FILE_FORMAT_LAS;
    case PointFormat::kXyz:
      return v1::FILE_FORMAT_XYZ;
    case PointFormat::kObj:
      return v1::FILE_FORMAT_OBJ;
    case PointFormat::kUnknown:
      break;
  }
  return v1::FILE_FORMAT_UNSPECIFIED;
}

absl::StatusOr<PointFormat> FromProto(v1::FileFormat format, std::string_view field) {
  switch (format) {
    case v1::FILE_FORMAT_UNSPECIFIED:
      return PointFormat::kUnknown;
    case v1::FILE_FORMAT_PLY:
      return PointFormat::kPly;
    case v1::FILE_FORMAT_PCD:
      return PointFormat::kPcd;
    case v1::FILE_FORMAT_LAS:
      return PointFormat::kLas;
    case v1::FILE_FORMAT_XYZ:
      return PointFormat::kXyz;
    case v1::FILE_FORMAT_OBJ:
      return PointFormat::kObj;
    default:
      break;
  }
  return FieldError(field, absl::StrCat("unknown file format ", static_cast<int>(format)));
}

void ToProto(const Brush& brush, v1::Brush* out) {
  out->set_shape(brush.shape == BrushShape::kBox ? v1::BRUSH_SHAPE_BOX : v1::BRUSH_SHAPE_ELLIPSOID);
  out->mutable_center()->set_x(brush.center.x());
  out->mutable_center()->set_y(brush.center.y());
  out->mutable_center()->set_z(brush.center.z());
  out->mutable_half_extents()->set_x(brush.half_extents.x());
  out->mutable_half_extents()->set_y(brush.half_extents.y());
  out->mutable_half_extents()->set_z(brush.half_extents.z());
  out->mutable_rotation()->set_w(brush.rotation.w());
  out->mutable_rotation()->set_x(brush.rotation.x());
  out->mutable_rotation()->set_y(brush.rotation.y());
  out->mutable_rotation()->set_z(brush.rotation.z());
}

absl::StatusOr<Brush> FromProto(const v1::Brush& brush, std::string_view field) {
  Brush out;
  switch (brush.shape()) {
    case v1::BRUSH_SHAPE_BOX:
      out.shape = BrushShape::kBox;
      break;
    case v1::BRUSH_SHAPE_ELLIPSOID:
      out.shape = BrushShape::kEllipsoid;
      break;
    default:
      return FieldError(absl::StrCat(AbslView(field), ".shape"),
                        "must be BRUSH_SHAPE_BOX or BRUSH_SHAPE_ELLIPSOID");
  }
  if (!brush.has_half_extents()) {
    return FieldError(absl::StrCat(AbslView(field), ".half_extents"), "required");
  }
  out.center = {brush.center().x(), brush.center().y(), brush.center().z()};
  out.half_extents = {brush.half_extents().x(), brush.half_extents().y(), brush.half_extents().z()};
  if (brush.has_rotation()) {
    out.rotation = Eigen::Quaterniond(brush.rotation().w(), brush.rotation().x(),
                                      brush.rotation().y(), brush.rotation().z());
  }
  if (absl::Status s = Validate(out); !s.ok()) {
    return FieldError(field, s.message());
  }
  return out;
}

namespace {

constexpr std::pair<OptionType, v1::ParamType> kParamTypes[] = {
    {OptionType::kInt, v1::PARAM_TYPE_INT},         {OptionType::kReal, v1::PARAM_TYPE_REAL},
    {OptionType::kBool, v1::PARAM_TYPE_BOOL},       {OptionType::kChoice, v1::PARAM_TYPE_CHOICE},
    {OptionType::kVector3, v1::PARAM_TYPE_VECTOR3}, {OptionType::kBrush, v1::PARAM_TYPE_BRUSH},
    {OptionType::kSeed, v1::PARAM_TYPE_SEED},
};

}  // namespace

void ToProto(const OptionInfo& info, v1::ToolParam* out) {
  out->set_name(info.name);
  out->set_default_value(info.default_value);
  out->set_help(info.help);
  for (const auto& [type, wire_type] : kParamTypes) {
    if (type == info.type) out->set_type(wire_type);
  }
  if (info.min.has_value()) out->set_min(*info.min);
  if (info.max.has_value()) out->set_max(*info.max);
  out->set_min_exclusive(info.min_exclusive);
  out->set_max_exclusive(info.max_exclusive);
  for (const std::string& c : info.choices) out->add_choices(c);
  out->set_unit(info.unit);
  out->set_auto_default(info.auto_default);
  out->set_required(info.required);
}

OptionInfo FromProto(const v1::ToolParam& param) {
  OptionInfo info;
  info.name = param.name();
  info.default_value = param.default_value();
  info.help = param.help();
  for (const auto& [type, wire_type] : kParamTypes) {
    if (wire_type == param.type()) info.type = type;
  }
  if (param.has_min()) info.min = param.min();
  if (param.has_max()) info.max = param.max();
  info.min_exclusive = param.min_exclusive();
  info.max_exclusive = param.max_exclusive();
  info.choices.assign(param.choices().begin(), param.choices().end());
  info.unit = param.unit();
  info.auto_default = param.auto_default();
  info.required = param.required();
  return info;
}

namespace {

// PointSet or PointSnapshot.
template <typename Points>
void FillSchemaOf(const Points& set, v1::Schema* out) {
  out->mutable_origin()->set_x(set.origin().x());
  out->mutable_origin()->set_y(set.origin().y());
  out->mutable_origin()->set_z(set.origin().z());
  out->set_has_normals(set.has_normals());
  out->set_has_colors(set.has_colors());
  out->set_has_radii(set.has_radii());
  out->clear_attributes();
  for (const AttributeSpec& spec : set.attributes()) {
    v1::Attribute* a = out->add_attributes();
    a->set_name(spec.name);
    a->set_type(ToProto(spec.type));
  }
}

}  // namespace

void FillSchema(const PointSet& set, v1::Schema* out) { FillSchemaOf(set, out); }
void FillSchema(const PointSnapshot& set, v1::Schema* out) { FillSchemaOf(set, out); }

absl::StatusOr<PointSet> SetFromSchema(const v1::Schema& schema, std::string_view field) {
  const Eigen::Vector3d origin(schema.origin().x(), schema.origin().y(), schema.origin().z());
  if (!origin.allFinite())
    return FieldError(absl::StrCat(AbslView(field), ".origin"), "not finite");
  PointSet set(origin);
  if (schema.has_normals()) set.EnableNormals();
  if (schema.has_colors()) set.EnableColors();
  if (schema.has_radii()) set.EnableRadii();
  for (int i = 0; i < schema.attributes_size(); ++i) {
    const std::string f = absl::StrCat(AbslView(field), ".attributes[", i, "]");
    absl::StatusOr<ScalarType> type = FromProto(schema.attributes(i).type(), f);
    if (!type.ok()) return type.status();
    if (absl::Status s = set.AddAttribute({schema.attributes(i).name(), *type}); !s.ok()) {
      return FieldError(f, s.message());
    }
  }
  return set;
}

ChunkLayout LayoutOf(const PointSet& set) {
  ChunkLayout layout;
  layout.normals = set.has_normals();
  layout.colors = set.has_colors();
  layout.radii = set.has_radii();
  layout.attributes = set.attributes().size();
  return layout;
}

std::size_t BytesPerPoint(const ChunkLayout& layout) {
  std::size_t bytes = sizeof(PointId);
  if (layout.ids_only) return bytes;
  bytes += 3 * sizeof(float);
  if (layout.normals) bytes += 3 * sizeof(float);
  if (layout.colors) bytes += 4;
  if (layout.radii) bytes += sizeof(float);
  bytes += layout.attributes * sizeof(double);
  return bytes;
}

void PackBatch(const PointBatch& batch, bool ids_only, v1::PointChunk* out) {
  out->Clear();
  out->set_count(static_cast<std::uint32_t>(batch.ids.size()));
  PutRaw(batch.ids, out->mutable_ids());
  if (ids_only) return;
  PutRaw(batch.positions, out->mutable_positions());
  PutRaw(batch.normals, out->mutable_normals());
  PutRaw(batch.colors, out->mutable_colors());
  PutRaw(batch.radii, out->mutable_radii());
  for (const auto& column : batch.attributes) PutRaw(column, out->add_attributes());
}

namespace {

// Clears `out` and reserves room for `reserve` points of `set`'s schema.
template <typename Columns>
void StartChunk(const Columns& set, std::size_t reserve, v1::PointChunk* out) {
  out->Clear();
  out->mutable_ids()->reserve(reserve * sizeof(PointId));
  out->mutable_positions()->reserve(reserve * 3 * sizeof(float));
  if (set.has_normals()) out->mutable_normals()->reserve(reserve * 3 * sizeof(float));
  if (set.has_colors()) out->mutable_colors()->reserve(reserve * 4);
  if (set.has_radii()) out->mutable_radii()->reserve(reserve * sizeof(float));
  for (std::size_t i = 0; i < set.attributes().size(); ++i) {
    out->add_attributes()->reserve(reserve * sizeof(double));
  }
}

// Appends the live points among `slots` of `set` (a PointSet, or one chunk of a
// PointSnapshot: the same accessors) to a chunk started by StartChunk.
template <typename Columns, typename SlotRange>
void AppendLive(const Columns& set, const SlotRange& slots, v1::PointChunk* out) {
  std::string* ids = out->mutable_ids();
  std::string* positions = out->mutable_positions();
  std::string* normals = out->mutable_normals();
  std::string* colors = out->mutable_colors();
  std::string* radii = out->mutable_radii();
  std::uint32_t count = out->count();
  for (Slot slot : slots) {
    if (slot >= set.slot_count() || !set.is_live(slot)) continue;
    const PointId id = set.id(slot);
    AppendRaw(&id, 1, ids);
    AppendRaw(set.positions()[slot].data(), 3, positions);
    if (set.has_normals()) AppendRaw(set.normals()[slot].data(), 3, normals);
    if (set.has_colors()) AppendRaw(&set.colors()[slot], 1, colors);
    if (set.has_radii()) AppendRaw(&set.radii()[slot], 1, radii);
    for (std::size_t i = 0; i < set.attributes().size(); ++i) {
      AppendRaw(&set.attribute(static_cast<int>(i))[slot], 1,
                out->mutable_attributes(static_cast<int>(i)));
    }
    ++count;
  }
  out->set_count(count);
}

template <typename SlotRange>
void PackLive(const PointSet& set, const SlotRange& slots, std::size_t reserve,
              v1::PointChunk* out) {
  StartChunk(set, reserve, out);
  AppendLive(set, slots, out);
}

// Iterates slots [begin, end) without materialising them.
struct SlotIota {
  Slot begin_slot;
  Slot end_slot;
  struct Iterator {
    Slot s;
    Slot operator*() const { return s; }
    Iterator& operator++() {
      ++s;
      return *this;
    }
    bool operator!=(const Iterator& o) const { return s != o.s; }
  };
  Iterator begin() const { return {begin_slot}; }
  Iterator end() const { return {end_slot}; }
};

}  // namespace

void PackSlots(const PointSet& set, std::span<const Slot> slots, v1::PointChunk* out) {
  PackLive(set, slots, slots.size(), out);
}

void PackSlotRange(const PointSet& set, Slot begin, Slot end, v1::PointChunk* out) {
  end = std::min<Slot>(end, static_cast<Slot>(set.slot_count()));
  begin = std::min(begin, end);
  PackLive(set, SlotIota{begin, end}, end - begin, out);
}

void PackSnapshotRange(const PointSnapshot& snapshot, Slot begin, Slot end, v1::PointChunk* out) {
  end = std::min<Slot>(end, static_cast<Slot>(snapshot.slot_count()));
  begin = std::min(begin, end);
  StartChunk(snapshot, end - begin, out);
  constexpr Slot kChunk = PointSnapshot::kChunkSlots;
  for (Slot s = begin; s < end;) {
    const PointSnapshot::ChunkView view = snapshot.chunk(s / kChunk);
    const Slot local_begin = s - view.first_slot();
    const Slot local_end = std::min<Slot>(end - view.first_slot(), kChunk);
    AppendLive(view, SlotIota{local_begin, local_end}, out);
    s = view.first_slot() + local_end;
  }
}

absl::StatusOr<PointBatch> UnpackChunk(const v1::PointChunk& chunk, const ChunkLayout& layout,
                                       std::string_view field) {
  const std::size_t n = chunk.count();
  PointBatch batch;
  if (absl::Status s = GetRaw(chunk.ids(), n, field, "ids", &batch.ids); !s.ok()) return s;
  if (layout.ids_only) {
    if (!chunk.positions().empty() || !chunk.normals().empty() || !chunk.colors().empty() ||
        !chunk.radii().empty() || chunk.attributes_size() != 0) {
      return FieldError(field, "carries point values where only ids are expected");
    }
    return batch;
  }
  if (absl::Status s = GetRaw(chunk.positions(), n, field, "positions", &batch.positions);
      !s.ok()) {
    return s;
  }
  for (const Eigen::Vector3f& p : batch.positions) {
    if (!p.allFinite()) return FieldError(field, "positions holds a non-finite coordinate");
  }
  auto optional = [&](const std::string& bytes, bool present, std::string_view array,
                      auto* column) -> absl::Status {
    if (!present) {
      if (!bytes.empty()) {
        return FieldError(field, absl::StrCat(AbslView(array), " given but the schema lacks it"));
      }
      return absl::OkStatus();
    }
    return GetRaw(bytes, n, field, array, column);
  };
  if (auto s = optional(chunk.normals(), layout.normals, "normals", &batch.normals); !s.ok()) {
    return s;
  }
  if (auto s = optional(chunk.colors(), layout.colors, "colors", &batch.colors); !s.ok()) {
    return s;
  }
  if (auto s = optional(chunk.radii(), layout.radii, "radii", &batch.radii); !s.ok()) return s;
  // An empty batch may leave out its (empty) attribute arrays.
  if (n == 0 && chunk.attributes_size() == 0) {
    batch.attributes.resize(layout.attributes);
    return batch;
  }
  if (static_cast<std::size_t>(chunk.attributes_size()) != layout.attributes) {
    return FieldError(field, absl::StrCat("holds ", chunk.attributes_size(),
                                          " attribute arrays, the schema has ", layout.attributes));
  }
  batch.attributes.resize(layout.attributes);
  for (std::size_t i = 0; i < layout.attributes; ++i) {
    if (auto s = GetRaw(chunk.attributes(static_cast<int>(i)), n, field,
                        absl::StrCat("attributes[", i, "]"), &batch.attributes[i]);
        !s.ok()) {
      return s;
    }
  }
  return batch;
}

void PackDelta(const Delta& delta, v1::DeltaEvent* out) {
  out->Clear();
  out->set_version(delta.version);
  PackBatch(delta.removed, /*ids_only=*/true, out->mutable_removed());
  PackBatch(delta.changed_after, false, out->mutable_changed());
  PackBatch(delta.added, false, out->mutable_added());
  ColumnsToProto(delta.add_columns, out->mutable_add_columns());
  ColumnsToProto(delta.drop_columns, out->mutable_drop_columns());
}

absl::StatusOr<Delta> UnpackDelta(const v1::DeltaEvent& event, const PointSet& target) {
  Delta delta;
  delta.version = event.version();
  absl::StatusOr<unsigned> add = ColumnsFromProto(event.add_columns(), "delta.add_columns");
  if (!add.ok()) return add.status();
  absl::StatusOr<unsigned> drop = ColumnsFromProto(event.drop_columns(), "delta.drop_columns");
  if (!drop.ok()) return drop.status();
  delta.add_columns = *add;
  delta.drop_columns = *drop;
  ChunkLayout layout = LayoutOf(target);
  layout.normals = layout.normals || (*add & kNormalColumn);
  layout.colors = layout.colors || (*add & kColorColumn);
  layout.radii = layout.radii || (*add & kRadiusColumn);
  ChunkLayout ids_only;
  ids_only.ids_only = true;
  absl::StatusOr<PointBatch> removed = UnpackChunk(event.removed(), ids_only, "delta.removed");
  if (!removed.ok()) return removed.status();
  absl::StatusOr<PointBatch> changed = UnpackChunk(event.changed(), layout, "delta.changed");
  if (!changed.ok()) return changed.status();
  absl::StatusOr<PointBatch> added = UnpackChunk(event.added(), layout, "delta.added");
  if (!added.ok()) return added.status();
  delta.removed = std::move(*removed);
  delta.changed_after = std::move(*changed);
  delta.added = std::move(*added);
  return delta;
}

std::size_t DeltaBytes(const Delta& delta) {
  auto batch_bytes = [](const PointBatch& b) {
    std::size_t bytes = b.ids.size() * sizeof(PointId) +
                        b.positions.size() * sizeof(Eigen::Vector3f) +
                        b.normals.size() * sizeof(Eigen::Vector3f) +
                        b.colors.size() * sizeof(Rgba) + b.radii.size() * sizeof(float);
    for (const auto& a : b.attributes) bytes += a.size() * sizeof(double);
    return bytes;
  };
  return sizeof(Delta) + batch_bytes(delta.removed) + batch_bytes(delta.changed_before) +
         batch_bytes(delta.changed_after) + batch_bytes(delta.added);
}

}  // namespace scanclean::wire
