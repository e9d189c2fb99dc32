#include "server/core/io/io_util.h"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "fast_float/fast_float.h"
#include "server/core/status_util.h"

namespace scanclean::io_internal {

absl::Status ErrorAtByte(std::string_view name, std::uint64_t offset, std::string_view what) {
  return absl::InvalidArgumentError(
      absl::StrCat(AbslView(name), ": byte ", offset, ": ", AbslView(what)));
}

absl::Status ErrorAtLine(std::string_view name, std::uint64_t line, std::string_view what) {
  return absl::InvalidArgumentError(
      absl::StrCat(AbslView(name), ": line ", line, ": ", AbslView(what)));
}

absl::Status LimitError(std::string_view name, std::string_view what) {
  return absl::ResourceExhaustedError(absl::StrCat(AbslView(name), ": ", AbslView(what)));
}

absl::Status FileError(std::string_view name, std::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat(AbslView(name), ": ", AbslView(what)));
}

absl::Status CancelledRead(std::string_view name) {
  return absl::CancelledError(absl::StrCat(AbslView(name), ": read cancelled"));
}

absl::Status CheckPointCount(const ReadContext& ctx, std::uint64_t count) {
  if (count > ctx.options->limits.max_points) {
    return LimitError(ctx.name,
                      absl::StrCat("header declares ", count, " points, more than the limit of ",
                                   ctx.options->limits.max_points));
  }
  return absl::OkStatus();
}

absl::Status CheckAttributeCount(const ReadContext& ctx, std::size_t count) {
  if (count > static_cast<std::size_t>(std::max(0, ctx.options->limits.max_attributes))) {
    return LimitError(ctx.name, absl::StrCat(count, " extra attributes, more than the limit of ",
                                             ctx.options->limits.max_attributes));
  }
  return absl::OkStatus();
}

namespace {

template <typename T>
T SaturateRound(double value) {
  if (std::isnan(value)) return 0;
  const double r = std::nearbyint(value);
  if (r <= static_cast<double>(std::numeric_limits<T>::lowest())) {
    return std::numeric_limits<T>::lowest();
  }
  if (r >= static_cast<double>(std::numeric_limits<T>::max())) {
    return std::numeric_limits<T>::max();
  }
  return static_cast<T>(r);
}

template <typename T>
void StoreRaw(T value, std::uint8_t* dst) {
  std::memcpy(dst, &value, sizeof(T));
}

}  // namespace

double QuantizeToType(ScalarType type, double value) {
  switch (type) {
    case ScalarType::kInt8:
      return SaturateRound<std::int8_t>(value);
    case ScalarType::kUInt8:
      return SaturateRound<std::uint8_t>(value);
    case ScalarType::kInt16:
      return SaturateRound<std::int16_t>(value);
    case ScalarType::kUInt16:
      return SaturateRound<std::uint16_t>(value);
    case ScalarType::kInt32:
      return SaturateRound<std::int32_t>(value);
    case ScalarType::kUInt32:
      return SaturateRound<std::uint32_t>(value);
    case ScalarType::kInt64:
      return static_cast<double>(SaturateRound<std::int64_t>(value));
    case ScalarType::kUInt64:
      return static_cast<double>(SaturateRound<std::uint64_t>(value));
    case ScalarType::kFloat32:
      return static_cast<float>(value);
    case ScalarType::kFloat64:
      return value;
  }
  return value;
}

void StoreScalar(ScalarType type, double value, std::uint8_t* dst) {
  switch (type) {
    case ScalarType::kInt8:
      return StoreRaw(SaturateRound<std::int8_t>(value), dst);
    case ScalarType::kUInt8:
      return StoreRaw(SaturateRound<std::uint8_t>(value), dst);
    case ScalarType::kInt16:
      return StoreRaw(SaturateRound<std::int16_t>(value), dst);
    case ScalarType::kUInt16:
      return StoreRaw(SaturateRound<std::uint16_t>(value), dst);
    case ScalarType::kInt32:
      return StoreRaw(SaturateRound<std::int32_t>(value), dst);
    case ScalarType::kUInt32:
      return StoreRaw(SaturateRound<std::uint32_t>(value), dst);
    case ScalarType::kInt64:
      return StoreRaw(SaturateRound<std::int64_t>(value), dst);
    case ScalarType::kUInt64:
      return StoreRaw(SaturateRound<std::uint64_t>(value), dst);
    case ScalarType::kFloat32:
      return StoreRaw(static_cast<float>(value), dst);
    case ScalarType::kFloat64:
      return StoreRaw(value, dst);
  }
}

void AppendScalar(ScalarType type, double value, std::string* out) {
  std::uint8_t buf[8];
  StoreScalar(type, value, buf);
  out->append(reinterpret_cast<const char*>(buf), ScalarTypeSize(type));
}

void AppendDouble(double value, std::string* out) {
  char buf[40];
  if (std::isnan(value)) {
    out->append("nan");
    return;
  }
  const auto result = std::to_chars(buf, buf + sizeof(buf), value);
  out->append(buf, result.ptr - buf);
}

void AppendFloat(float value, std::string* out) {
  char buf[40];
  if (std::isnan(value)) {
    out->append("nan");
    return;
  }
  const auto result = std::to_chars(buf, buf + sizeof(buf), value);
  out->append(buf, result.ptr - buf);
}

void AppendInt(std::int64_t value, std::string* out) {
  char buf[24];
  const auto result = std::to_chars(buf, buf + sizeof(buf), value);
  out->append(buf, result.ptr - buf);
}

void AppendNumber(ScalarType type, double value, std::string* out) {
  switch (type) {
    case ScalarType::kFloat32:
      return AppendFloat(static_cast<float>(value), out);
    case ScalarType::kFloat64:
      return AppendDouble(value, out);
    case ScalarType::kUInt64: {
      char buf[24];
      const auto result =
          std::to_chars(buf, buf + sizeof(buf), SaturateRound<std::uint64_t>(value));
      out->append(buf, result.ptr - buf);
      return;
    }
    default:
      return AppendInt(static_cast<std::int64_t>(QuantizeToType(type, value)), out);
  }
}

const char* ParseDouble(const char* p, const char* end, double* value) {
  if (p >= end) return nullptr;
  const char* start = p;
  if (*p == '+' && p + 1 < end && *(p + 1) != '-' && *(p + 1) != '+') start = p + 1;
  const auto result = fast_float::from_chars(start, end, *value);
  if (result.ec != std::errc() || result.ptr == start) return nullptr;
  return result.ptr;
}

std::vector<std::string_view> SplitWords(std::string_view line) {
  std::vector<std::string_view> words;
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && TextScanner::IsSpace(line[i])) ++i;
    std::size_t j = i;
    while (j < line.size() && !TextScanner::IsSpace(line[j])) ++j;
    if (j > i) words.push_back(line.substr(i, j - i));
    i = j;
  }
  return words;
}

bool ReadHeaderLine(std::span<const std::uint8_t> bytes, std::size_t* pos, std::string_view* line,
                    std::size_t max_len) {
  const std::size_t start = *pos;
  if (start >= bytes.size()) return false;
  const std::size_t limit = std::min(bytes.size(), start + max_len);
  const void* nl = std::memchr(bytes.data() + start, '\n', limit - start);
  if (nl == nullptr) return false;
  std::size_t stop = static_cast<const std::uint8_t*>(nl) - bytes.data();
  *pos = stop + 1;
  if (stop > start && bytes[stop - 1] == '\r') --stop;
  *line = std::string_view(reinterpret_cast<const char*>(bytes.data()) + start, stop - start);
  return true;
}

absl::Status PointBuilder::AddAttribute(std::string_view file, AttributeSpec spec, int* index) {
  for (const AttributeSpec& existing : specs) {
    if (existing.name == spec.name) {
      return FileError(file, absl::StrCat("duplicate attribute '", spec.name, "'"));
    }
  }
  if (spec.name.empty()) return FileError(file, "empty attribute name");
  specs.push_back(std::move(spec));
  attributes.emplace_back();
  *index = static_cast<int>(specs.size() - 1);
  return absl::OkStatus();
}

void PointBuilder::Reserve(std::size_t n) {
  xyz.reserve(3 * n);
  if (has_normals) normals.reserve(n);
  if (has_colors) colors.reserve(n);
  if (has_radii) radii.reserve(n);
  for (auto& column : attributes) column.reserve(n);
}

Eigen::Vector3d OriginFromBounds(const double lo[3], const double hi[3]) {
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  for (int axis = 0; axis < 3; ++axis) {
    const double centre = 0.5 * lo[axis] + 0.5 * hi[axis];
    const double half = 0.5 * hi[axis] - 0.5 * lo[axis];
    if (std::abs(centre) >= 1.0 && std::abs(centre) > 4.0 * half) origin[axis] = std::round(centre);
  }
  return origin;
}

Eigen::Vector3d ChooseOrigin(std::span<const double> xyz) {
  BoundsPass bounds;
  for (std::size_t i = 0; i + 2 < xyz.size(); i += 3) bounds.Add(&xyz[i]);
  if (bounds.valid == 0) return Eigen::Vector3d::Zero();
  return OriginFromBounds(bounds.lo, bounds.hi);
}

absl::StatusOr<PointSet> MakeDirectSet(std::string_view name, PointBuilder& builder,
                                       const BoundsPass& bounds) {
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  if (bounds.valid > 0) {
    origin = OriginFromBounds(bounds.lo, bounds.hi);
    for (int k = 0; k < 3; ++k) {
      if (!(std::max(std::abs(bounds.lo[k] - origin[k]), std::abs(bounds.hi[k] - origin[k])) <
            1e30)) {
        return FileError(name, "coordinates span too wide a range to be held as float32 offsets");
      }
    }
  }
  PointSet set(origin);
  if (builder.has_normals) set.EnableNormals();
  if (builder.has_colors) set.EnableColors();
  if (builder.has_radii) set.EnableRadii();
  for (const AttributeSpec& spec : builder.specs) {
    absl::Status status = set.AddAttribute(spec);
    if (!status.ok()) return FileError(name, std::string(status.message()));
  }
  set.Reserve(bounds.valid);
  set.metadata() = std::move(builder.metadata);
  return set;
}

absl::StatusOr<PointSet> FinishPoints(std::string_view name, PointBuilder&& builder) {
  const std::size_t n = builder.size();
  const Eigen::Vector3d origin = ChooseOrigin(builder.xyz);
  constexpr double kMaxLocal = 1e30;
  PointSet set(origin);
  if (builder.has_normals) set.EnableNormals();
  if (builder.has_colors) set.EnableColors();
  if (builder.has_radii) set.EnableRadii();
  for (const AttributeSpec& spec : builder.specs) {
    absl::Status status = set.AddAttribute(spec);
    if (!status.ok()) return FileError(name, std::string(status.message()));
  }
  set.Reserve(n);
  for (std::size_t i = 0; i < n; ++i) {
    const double x = builder.xyz[3 * i] - origin.x();
    const double y = builder.xyz[3 * i + 1] - origin.y();
    const double z = builder.xyz[3 * i + 2] - origin.z();
    if (!(std::abs(x) < kMaxLocal && std::abs(y) < kMaxLocal && std::abs(z) < kMaxLocal)) {
      return FileError(
          name, absl::StrCat("point ", i, " lies too far from the others (", builder.xyz[3 * i],
                             ", ", builder.xyz[3 * i + 1], ", ", builder.xyz[3 * i + 2],
                             ") to be held as float32 offsets"));
    }
    set.Add(Eigen::Vector3f(static_cast<float>(x), static_cast<float>(y), static_cast<float>(z)));
  }
  builder.xyz.clear();
  builder.xyz.shrink_to_fit();
  if (builder.has_normals)
    std::copy(builder.normals.begin(), builder.normals.begin() + n, set.mutable_normals().begin());
  if (builder.has_colors)
    std::copy(builder.colors.begin(), builder.colors.begin() + n, set.mutable_colors().begin());
  if (builder.has_radii)
    std::copy(builder.radii.begin(), builder.radii.begin() + n, set.mutable_radii().begin());
  for (std::size_t a = 0; a < builder.attributes.size(); ++a) {
    std::copy(builder.attributes[a].begin(), builder.attributes[a].begin() + n,
              set.mutable_attribute(static_cast<int>(a)).begin());
  }
  set.metadata() = std::move(builder.metadata);
  return set;
}

std::string Base64Encode(std::string_view bytes) {
  return absl::Base64Escape(absl::string_view(bytes.data(), bytes.size()));
}

bool Base64Decode(std::string_view text, std::string* bytes) {
  return absl::Base64Unescape(absl::string_view(text.data(), text.size()), bytes);
}

std::vector<Slot> LiveSlots(const PointSet& set) {
  std::vector<Slot> slots;
  slots.reserve(set.size());
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) slots.push_back(s);
  }
  return slots;
}

// --- 16-bit colour ----------------------------------------------------------------------------

std::optional<WideColor> FindWideColor(const PointSet& set) {
  if (!set.has_colors()) return std::nullopt;
  return FindWideAttributes(set);
}

std::optional<WideColor> FindWideAttributes(const PointSet& set) {
  auto find = [&](std::string_view name) {
    const int index = set.FindAttribute(name);
    return index >= 0 && set.attributes()[index].type == ScalarType::kUInt16 ? index : -1;
  };
  WideColor wide{find("red"), find("green"), find("blue"), find("alpha")};
  if (wide.red < 0 || wide.green < 0 || wide.blue < 0) return std::nullopt;
  return wide;
}

std::uint8_t NarrowColor(double value, bool wide_range) {
  const unsigned v = static_cast<unsigned>(QuantizeToType(ScalarType::kUInt16, value));
  return static_cast<std::uint8_t>(wide_range ? v >> 8 : std::min(v, 255u));
}

void DeriveColors(const WideColor& wide, PointSet* set) {
  set->EnableColors();
  const int channels[4] = {wide.red, wide.green, wide.blue, wide.alpha};
  bool wide_range = false;
  for (Slot s = 0; s < set->slot_count() && !wide_range; ++s) {
    if (!set->is_live(s)) continue;
    for (int c = 0; c < 3; ++c) wide_range |= set->attribute(channels[c])[s] > 255.0;
  }
  for (Slot s = 0; s < set->slot_count(); ++s) {
    if (!set->is_live(s)) continue;
    std::uint8_t rgba[4] = {0, 0, 0, 255};
    for (int c = 0; c < 4; ++c) {
      if (channels[c] >= 0) rgba[c] = NarrowColor(set->attribute(channels[c])[s], wide_range);
    }
    // A 16-bit alpha is opaque at 65535 whatever the colour channels use.
    if (wide.alpha >= 0) rgba[3] = NarrowColor(set->attribute(wide.alpha)[s], true);
    set->mutable_colors()[s] = Rgba{rgba[0], rgba[1], rgba[2], rgba[3]};
  }
}

// --- What a writer writes ---------------------------------------------------------------------

namespace {

bool ParseTriple(const std::map<std::string, std::string>& meta, const std::string& key,
                 Eigen::Vector3d* out) {
  auto it = meta.find(key);
  if (it == meta.end()) return false;
  const auto words = SplitWords(it->second);
  if (words.size() != 3) return false;
  for (int k = 0; k < 3; ++k) {
    const char* end = words[k].data() + words[k].size();
    if (ParseDouble(words[k].data(), end, &(*out)[k]) != end || !std::isfinite((*out)[k])) {
      return false;
    }
  }
  return true;
}

std::string Folded(std::string_view name, bool fold_case) {
  std::string out(name);
  if (fold_case) {
    for (char& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  }
  return out;
}

}  // namespace

std::optional<std::pair<Eigen::Vector3d, Eigen::Vector3d>> LasGridFromMetadata(
    const std::map<std::string, std::string>& meta) {
  Eigen::Vector3d scale, offset;
  if (!ParseTriple(meta, "las.scale", &scale) || !ParseTriple(meta, "las.offset", &offset)) {
    return std::nullopt;
  }
  if (!(scale.minCoeff() > 0.0)) return std::nullopt;
  return std::make_pair(scale, offset);
}

Eigen::Vector3d WritePlan::World(Slot slot) const {
  Eigen::Vector3d w = set->origin() + set->positions()[slot].cast<double>();
  if (las_grid.has_value()) {
    const auto& [scale, offset] = *las_grid;
    for (int k = 0; k < 3; ++k) {
      const double q = std::nearbyint((w[k] - offset[k]) / scale[k]);
      if (std::abs(q) < 2147483648.0) w[k] = q * scale[k] + offset[k];
    }
  }
  return w;
}

bool WritePlan::WorldExactInFloat32() const {
  if (set->origin().isZero() && !las_grid.has_value()) return true;  // float32 already
  for (Slot s : slots) {
    const Eigen::Vector3d w = World(s);
    for (int k = 0; k < 3; ++k) {
      if (static_cast<double>(static_cast<float>(w[k])) != w[k]) return false;
    }
  }
  return true;
}

WritePlan PlanWrite(const PointSet& set, std::vector<std::string> taken, bool fold_case,
                    bool wide_as_color) {
  WritePlan plan;
  plan.set = &set;
  plan.slots = LiveSlots(set);
  plan.las_grid = LasGridFromMetadata(set.metadata());
  if (wide_as_color) plan.wide = FindWideColor(set);
  std::vector<std::string> used;
  for (const std::string& name : taken) used.push_back(Folded(name, fold_case));
  auto is_used = [&](const std::string& name) {
    return std::find(used.begin(), used.end(), Folded(name, fold_case)) != used.end();
  };
  for (int a = 0; a < static_cast<int>(set.attributes().size()); ++a) {
    if (plan.wide.has_value() && (a == plan.wide->red || a == plan.wide->green ||
                                  a == plan.wide->blue || a == plan.wide->alpha)) {
      continue;
    }
    const std::string& own = set.attributes()[a].name;
    std::string name = own;
    for (int suffix = 2; is_used(name); ++suffix) name = absl::StrCat(own, "_", suffix);
    used.push_back(Folded(name, fold_case));
    plan.attributes.push_back(a);
    plan.attribute_names.push_back(std::move(name));
  }
  return plan;
}

ScalarType PositionType(const WritePlan& plan, std::optional<ScalarType> source_type) {
  if (source_type == ScalarType::kFloat64) return ScalarType::kFloat64;
  return plan.WorldExactInFloat32() ? ScalarType::kFloat32 : ScalarType::kFloat64;
}

std::uint8_t* StoreRadiusAndAttributes(const WritePlan& plan, Slot slot, std::uint8_t* dst) {
  const PointSet& set = *plan.set;
  if (set.has_radii()) {
    std::memcpy(dst, &set.radii()[slot], 4);
    dst += 4;
  }
  for (int a : plan.attributes) {
    const ScalarType type = set.attributes()[a].type;
    StoreScalar(type, set.attribute(a)[slot], dst);
    dst += ScalarTypeSize(type);
  }
  return dst;
}

void AppendRadiusAndAttributes(const WritePlan& plan, Slot slot, std::string* out) {
  const PointSet& set = *plan.set;
  if (set.has_radii()) {
    *out += ' ';
    AppendFloat(set.radii()[slot], out);
  }
  for (int a : plan.attributes) {
    *out += ' ';
    AppendNumber(set.attributes()[a].type, set.attribute(a)[slot], out);
  }
}

}  // namespace scanclean::io_internal
