#include "server/core/io/las.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <span>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "server/core/kd_index.h"
#include "server/core/status_util.h"

namespace scanclean::io_internal {
namespace {

constexpr std::size_t kHeader12 = 227;
constexpr std::size_t kHeader13 = 235;
constexpr std::size_t kHeader14 = 375;
constexpr std::size_t kVlrHeader = 54;
constexpr std::size_t kEvlrHeader = 60;

int MinRecordLength(int format) {
  switch (format) {
    case 0:
      return 20;
    case 1:
      return 28;
    case 2:
      return 26;
    case 3:
      return 34;
    case 6:
      return 30;
    case 7:
      return 36;
    case 8:
      return 38;
    default:
      return -1;
  }
}
bool HasGpsTime(int format) { return format == 1 || format == 3 || format >= 6; }
bool HasRgb(int format) { return format == 2 || format == 3 || format == 7 || format == 8; }
bool IsExtended(int format) { return format >= 6; }

// Attribute columns a LAS point carries, in the order they are added.
enum Field : int {
  kIntensity,
  kReturnNumber,
  kNumberOfReturns,
  kScanDirection,
  kEdgeOfFlightLine,
  kClassification,
  kSynthetic,
  kKeyPoint,
  kWithheld,
  kOverlap,
  kScannerChannel,
  kScanAngleRank,
  kScanAngle,
  kUserData,
  kPointSourceId,
  kGpsTime,
  kRed,
  kGreen,
  kBlue,
  kNir,
  kFieldCount
};

struct FieldInfo {
  std::string_view name;
  ScalarType type;
};
constexpr std::array<FieldInfo, kFieldCount> kFields = {{
    {"intensity", ScalarType::kUInt16},
    {"return_number", ScalarType::kUInt8},
    {"number_of_returns", ScalarType::kUInt8},
    {"scan_direction_flag", ScalarType::kUInt8},
    {"edge_of_flight_line", ScalarType::kUInt8},
    {"classification", ScalarType::kUInt8},
    {"synthetic", ScalarType::kUInt8},
    {"key_point", ScalarType::kUInt8},
    {"withheld", ScalarType::kUInt8},
    {"overlap", ScalarType::kUInt8},
    {"scanner_channel", ScalarType::kUInt8},
    {"scan_angle_rank", ScalarType::kInt8},
    {"scan_angle", ScalarType::kInt16},
    {"user_data", ScalarType::kUInt8},
    {"point_source_id", ScalarType::kUInt16},
    {"gps_time", ScalarType::kFloat64},
    {"red", ScalarType::kUInt16},
    {"green", ScalarType::kUInt16},
    {"blue", ScalarType::kUInt16},
    {"nir", ScalarType::kUInt16},
}};

bool FormatHasField(int format, int field) {
  switch (field) {
    case kOverlap:
    case kScannerChannel:
    case kScanAngle:
      return IsExtended(format);
    case kScanAngleRank:
      return !IsExtended(format);
    case kGpsTime:
      return HasGpsTime(format);
    case kRed:
    case kGreen:
    case kBlue:
      return HasRgb(format);
    case kNir:
      return format == 8;
    default:
      return true;
  }
}

std::string FixedString(const std::uint8_t* p, std::size_t n) {
  std::size_t len = 0;
  while (len < n && p[len] != 0) ++len;
  return std::string(reinterpret_cast<const char*>(p), len);
}

std::string Triple(double a, double b, double c) {
  std::string s;
  AppendDouble(a, &s);
  s += ' ';
  AppendDouble(b, &s);
  s += ' ';
  AppendDouble(c, &s);
  return s;
}

bool ParseMetaInt(const std::map<std::string, std::string>& meta, const std::string& key,
                  std::int64_t* out) {
  auto it = meta.find(key);
  return it != meta.end() && absl::SimpleAtoi(it->second, out);
}

std::string ToHex(const std::uint8_t* p, std::size_t n) {
  static constexpr char kDigits[] = "0123456789abcdef";
  std::string s;
  for (std::size_t i = 0; i < n; ++i) {
    s += kDigits[p[i] >> 4];
    s += kDigits[p[i] & 15];
  }
  return s;
}

bool FromHex(std::string_view hex, std::uint8_t* out, std::size_t n) {
  if (hex.size() != 2 * n) return false;
  auto digit = [](char c) -> int {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
  };
  for (std::size_t i = 0; i < n; ++i) {
    const int hi = digit(hex[2 * i]), lo = digit(hex[2 * i + 1]);
    if (hi < 0 || lo < 0) return false;
    out[i] = static_cast<std::uint8_t>(hi * 16 + lo);
  }
  return true;
}

// Walks `count` variable length records in [begin, end); returns the bytes of those kept (all
// but the extra-bytes description, which no longer matches once extra bytes are dropped).
absl::Status WalkVlrs(const ReadContext& ctx, std::size_t begin, std::size_t end,
                      std::uint64_t count, bool extended, std::string* kept,
                      std::uint64_t* kept_count) {
  const std::size_t header = extended ? kEvlrHeader : kVlrHeader;
  std::size_t pos = begin;
  for (std::uint64_t i = 0; i < count; ++i) {
    if (end - pos < header) {
      return ErrorAtByte(ctx.name, pos,
                         absl::StrCat(extended ? "extended " : "", "variable length record ", i,
                                      " of ", count, " overruns its block"));
    }
    const std::uint8_t* p = ctx.bytes.data() + pos;
    const std::string user = FixedString(p + 2, 16);
    const std::uint16_t record_id = LoadLE<std::uint16_t>(p + 18);
    const std::uint64_t length =
        extended ? LoadLE<std::uint64_t>(p + 20) : LoadLE<std::uint16_t>(p + 20);
    if (length > end - pos - header) {
      return ErrorAtByte(
          ctx.name, pos,
          absl::StrCat(extended ? "extended " : "", "variable length record ", i, " claims ",
                       length, " bytes but only ", end - pos - header, " remain"));
    }
    const std::size_t total = header + length;
    if (!(user == "LASF_Spec" && record_id == 4)) {
      kept->append(reinterpret_cast<const char*>(p), total);
      ++*kept_count;
    }
    pos += total;
  }
  return absl::OkStatus();
}

// World position of `slot` on the integer grid of `q`.
Eigen::Vector3i Quantize(const PointSet& set, Slot slot, const LasQuantization& q) {
  Eigen::Vector3i cell;
  for (int k = 0; k < 3; ++k) {
    const double w = set.origin()[k] + static_cast<double>(set.positions()[slot][k]);
    cell[k] = static_cast<std::int32_t>(std::llround((w - q.offset[k]) / q.scale[k]));
  }
  return cell;
}

// Distinct positions of `slots` that share a grid cell of `q` with another distinct position.
std::uint64_t MergedPositions(const PointSet& set, std::span<const Slot> slots,
                              const LasQuantization& q) {
  std::vector<std::array<double, 3>> world(slots.size());
  std::vector<std::array<std::int32_t, 3>> cells(slots.size());
  for (std::size_t i = 0; i < slots.size(); ++i) {
    const Eigen::Vector3d w = set.ToWorld(set.positions()[slots[i]]);
    world[i] = {w.x(), w.y(), w.z()};
    const Eigen::Vector3i c = Quantize(set, slots[i], q);
    cells[i] = {c.x(), c.y(), c.z()};
  }
  auto distinct = [](auto& v) {
    std::sort(v.begin(), v.end());
    return static_cast<std::uint64_t>(std::unique(v.begin(), v.end()) - v.begin());
  };
  const std::uint64_t positions = distinct(world);
  return positions - distinct(cells);
}

// The median distance from a point to its nearest neighbour at another position, over a
// sample of up to 4096 points (every n/4096-th); 0 when no two positions differ.
double MedianSpacing(const PointSet& set, std::span<const Slot> slots) {
  KdIndex index;
  if (!index.Build(set, slots).ok() || index.size() < 2) return 0.0;
  constexpr std::size_t kSample = 4096;
  const std::size_t stride = std::max<std::size_t>(1, slots.size() / kSample);
  std::vector<double> spacing;
  std::vector<Neighbor> neighbors;
  for (std::size_t i = 0; i < slots.size(); i += stride) {
    index.Knn(set.positions()[slots[i]], 8, &neighbors);
    for (const Neighbor& n : neighbors) {
      if (n.dist2 > 0.0f) {
        spacing.push_back(std::sqrt(static_cast<double>(n.dist2)));
        break;
      }
    }
  }
  if (spacing.empty()) return 0.0;
  std::nth_element(spacing.begin(), spacing.begin() + spacing.size() / 2, spacing.end());
  return spacing[spacing.size() / 2];
}

constexpr double kMaxInt32 = 2147483647.0;

// The finest power of ten at which `lo..hi` fits 32-bit integers about `offset`.
double FinestScale(double lo, double hi, double offset) {
  const double reach = std::max({std::abs(lo - offset), std::abs(hi - offset), 1e-300});
  return std::pow(10.0, std::ceil(std::log10(reach / kMaxInt32)));
}

// Scale and offset (see LasQuantization): a LAS source's, while the coordinates still fit
// 32-bit integers with them; otherwise the rounded centre as offset and per axis the largest
// power of ten at most 1/1000 of the median spacing (the extent's finest when that is finer),
// refined tenfold while distinct positions would merge and the extent allows.
absl::StatusOr<LasQuantization> ChooseQuantization(const PointSet& set, std::span<const Slot> slots,
                                                   const Interrupter* interrupter) {
  double lo[3] = {0, 0, 0}, hi[3] = {0, 0, 0};
  for (std::size_t i = 0; i < slots.size(); ++i) {
    const Eigen::Vector3d w = set.ToWorld(set.positions()[slots[i]]);
    for (int k = 0; k < 3; ++k) {
      lo[k] = i == 0 ? w[k] : std::min(lo[k], w[k]);
      hi[k] = i == 0 ? w[k] : std::max(hi[k], w[k]);
    }
  }
  LasQuantization q;
  // (+ 0.0 turns a rounded -0 into 0.)
  for (int k = 0; k < 3; ++k) q.offset[k] = std::round(0.5 * lo[k] + 0.5 * hi[k]) + 0.0;
  auto fits = [&](int k) {
    return std::abs((lo[k] - q.offset[k]) / q.scale[k]) < kMaxInt32 &&
           std::abs((hi[k] - q.offset[k]) / q.scale[k]) < kMaxInt32;
  };
  if (auto grid = LasGridFromMetadata(set.metadata()); grid.has_value()) {
    q.scale = grid->first;
    q.offset = grid->second;
    q.from_source = true;
    for (int k = 0; k < 3; ++k) {
      if (!fits(k)) q.from_source = false;
    }
    if (!q.from_source) {
      for (int k = 0; k < 3; ++k) q.offset[k] = std::round(0.5 * lo[k] + 0.5 * hi[k]) + 0.0;
    }
  }
  if (!q.from_source) {
    const double extent = std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]});
    double spacing = MedianSpacing(set, slots);
    if (!(spacing > 0.0)) spacing = extent > 0.0 ? extent * 1e-4 : 1.0;
    const double wanted = std::pow(10.0, std::floor(std::log10(spacing / 1000.0)));
    for (int k = 0; k < 3; ++k) {
      q.scale[k] = std::max(wanted, FinestScale(lo[k], hi[k], q.offset[k]));
    }
  }
  for (int k = 0; k < 3; ++k) {
    if (!fits(k) || !std::isfinite(q.scale[k]) || q.scale[k] <= 0.0) {
      return absl::InvalidArgumentError(absl::StrCat("coordinates from ", lo[k], " to ", hi[k],
                                                     " cannot be stored as LAS integers"));
    }
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("write cancelled");
  q.merged_positions = MergedPositions(set, slots, q);
  for (int refine = 0; !q.from_source && q.merged_positions > 0 && refine < 6; ++refine) {
    LasQuantization finer = q;
    bool any = false;
    for (int k = 0; k < 3; ++k) {
      const double next = q.scale[k] / 10.0;
      if (next >= FinestScale(lo[k], hi[k], q.offset[k])) {
        finer.scale[k] = next;
        any = true;
      }
    }
    if (!any) break;
    finer.merged_positions = MergedPositions(set, slots, finer);
    q = finer;
  }
  return q;
}

}  // namespace

absl::StatusOr<PointSet> ReadLas(const ReadContext& ctx) {
  const auto& bytes = ctx.bytes;
  if (bytes.size() < 4 || std::memcmp(bytes.data(), "LASF", 4) != 0) {
    return ErrorAtByte(ctx.name, 0, "not a LAS file (missing 'LASF' signature)");
  }
  if (bytes.size() < kHeader12) {
    return ErrorAtByte(
        ctx.name, bytes.size(),
        absl::StrCat("file ends inside the header (", bytes.size(), " of ", kHeader12, " bytes)"));
  }
  const std::uint8_t* h = bytes.data();
  const int major = h[24], minor = h[25];
  if (major != 1 || minor > 4) {
    return ErrorAtByte(ctx.name, 24, absl::StrCat("unsupported LAS version ", major, ".", minor));
  }
  const std::size_t header_size = LoadLE<std::uint16_t>(h + 94);
  const std::size_t min_header = minor >= 4 ? kHeader14 : (minor == 3 ? kHeader13 : kHeader12);
  if (header_size < min_header || header_size > bytes.size()) {
    return ErrorAtByte(ctx.name, 94,
                       absl::StrCat("header size ", header_size, " is invalid for LAS 1.", minor,
                                    " (file has ", bytes.size(), " bytes)"));
  }
  const std::uint64_t point_offset = LoadLE<std::uint32_t>(h + 96);
  const std::uint32_t vlr_count = LoadLE<std::uint32_t>(h + 100);
  const int format_byte = h[104];
  const int format = format_byte & 0x3F;
  const std::size_t record_length = LoadLE<std::uint16_t>(h + 105);
  if ((format_byte & 0xC0) != 0) {
    return ErrorAtByte(ctx.name, 104, "LAZ-compressed point data is not supported");
  }
  if (MinRecordLength(format) < 0) {
    return ErrorAtByte(
        ctx.name, 104,
        absl::StrCat("point data format ", format, " is not supported (0-3 and 6-8 are)"));
  }
  if (record_length < static_cast<std::size_t>(MinRecordLength(format))) {
    return ErrorAtByte(ctx.name, 105,
                       absl::StrCat("point record length ", record_length, " is below the ",
                                    MinRecordLength(format), " bytes of format ", format));
  }
  if (point_offset < header_size || point_offset > bytes.size()) {
    return ErrorAtByte(ctx.name, 96,
                       absl::StrCat("offset to point data ", point_offset,
                                    " lies outside the file (", bytes.size(), " bytes)"));
  }
  std::uint64_t count = LoadLE<std::uint32_t>(h + 107);
  if (minor >= 4) {
    const std::uint64_t count64 = LoadLE<std::uint64_t>(h + 247);
    if (count64 != 0) count = count64;
  }
  if (absl::Status s = CheckPointCount(ctx, count); !s.ok()) return s;
  ctx.report->points_in_file = count;
  const std::uint64_t available = bytes.size() - point_offset;
  if (count > available / record_length) {
    return ErrorAtByte(ctx.name, point_offset,
                       absl::StrCat("header declares ", count, " points of ", record_length,
                                    " bytes but only ", available, " bytes follow"));
  }
  PointBuilder b;
  std::string vlrs;
  std::uint64_t vlr_kept = 0;
  if (absl::Status s = WalkVlrs(ctx, header_size, point_offset, vlr_count, false, &vlrs, &vlr_kept);
      !s.ok()) {
    return s;
  }
  auto& meta = b.metadata;
  if (minor >= 4) {
    const std::uint64_t evlr_start = LoadLE<std::uint64_t>(h + 235);
    const std::uint32_t evlr_count = LoadLE<std::uint32_t>(h + 243);
    const std::uint64_t points_end = point_offset + count * record_length;
    if (evlr_count > 0) {
      if (evlr_start < points_end || evlr_start > bytes.size()) {
        return ErrorAtByte(ctx.name, 235,
                           absl::StrCat("extended records start at ", evlr_start,
                                        ", outside the file after the points"));
      }
      std::string evlrs;
      std::uint64_t evlr_kept = 0;
      if (absl::Status s =
              WalkVlrs(ctx, evlr_start, bytes.size(), evlr_count, true, &evlrs, &evlr_kept);
          !s.ok()) {
        return s;
      }
      if (evlr_kept > 0) {
        meta["las.evlrs"] = Base64Encode(evlrs);
        meta["las.evlr_count"] = absl::StrCat(evlr_kept);
      }
    }
  }
  double scale[3], offset[3];
  for (int k = 0; k < 3; ++k) {
    scale[k] = LoadLE<double>(h + 131 + 8 * k);
    offset[k] = LoadLE<double>(h + 155 + 8 * k);
    if (!(std::isfinite(scale[k]) && scale[k] != 0.0 && std::isfinite(offset[k]))) {
      return ErrorAtByte(ctx.name,
                         scale[k] == 0.0 || !std::isfinite(scale[k]) ? 131 + 8 * k : 155 + 8 * k,
                         "scale factors must be finite and non-zero and offsets finite");
    }
  }
  meta["las.version"] = absl::StrCat(major, ".", minor);
  meta["las.point_format"] = absl::StrCat(format);
  meta["las.scale"] = Triple(scale[0], scale[1], scale[2]);
  meta["las.offset"] = Triple(offset[0], offset[1], offset[2]);
  meta["las.file_source_id"] = absl::StrCat(LoadLE<std::uint16_t>(h + 4));
  meta["las.global_encoding"] = absl::StrCat(LoadLE<std::uint16_t>(h + 6));
  meta["las.guid"] = ToHex(h + 8, 16);
  meta["las.system_id"] = FixedString(h + 26, 32);
  meta["las.software"] = FixedString(h + 58, 32);
  meta["las.creation_day"] = absl::StrCat(LoadLE<std::uint16_t>(h + 90));
  meta["las.creation_year"] = absl::StrCat(LoadLE<std::uint16_t>(h + 92));
  if (vlr_kept > 0) {
    meta["las.vlrs"] = Base64Encode(vlrs);
    meta["las.vlr_count"] = absl::StrCat(vlr_kept);
  }
  ctx.report->format_detail = absl::StrCat("las ", major, ".", minor, " pdf ", format);

  // Columns.
  std::array<int, kFieldCount> column;
  column.fill(-1);
  for (int f = 0; f < kFieldCount; ++f) {
    if (!FormatHasField(format, f)) continue;
    if (absl::Status s =
            b.AddAttribute(ctx.name, {std::string(kFields[f].name), kFields[f].type}, &column[f]);
        !s.ok()) {
      return s;
    }
  }
  const std::size_t n = count;
  const std::uint8_t* base = bytes.data() + point_offset;
  const bool extended = IsExtended(format);
  const bool rgb = HasRgb(format);
  const std::size_t gps_offset = extended ? 22 : 20;
  const std::size_t rgb_offset = extended ? 30 : (format == 2 ? 20 : 28);
  // First pass: bounds for the origin and the colour range.
  BoundsPass bounds;
  std::uint32_t max_color = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const std::uint8_t* p = base + i * record_length;
    double xyz[3];
    for (int k = 0; k < 3; ++k) xyz[k] = LoadLE<std::int32_t>(p + 4 * k) * scale[k] + offset[k];
    bounds.Add(xyz);
    if (rgb) {
      max_color =
          std::max<std::uint32_t>(max_color, std::max({LoadLE<std::uint16_t>(p + rgb_offset),
                                                       LoadLE<std::uint16_t>(p + rgb_offset + 2),
                                                       LoadLE<std::uint16_t>(p + rgb_offset + 4)}));
    }
  }
  b.has_colors = rgb;
  absl::StatusOr<PointSet> made = MakeDirectSet(ctx.name, b, bounds);
  if (!made.ok()) return made.status();
  PointSet set = std::move(*made);
  const Eigen::Vector3d origin = set.origin();
  for (std::size_t i = 0; i < n; ++i) {
    const std::uint8_t* p = base + i * record_length;
    Eigen::Vector3f local;
    for (int k = 0; k < 3; ++k) {
      local[k] =
          static_cast<float>(LoadLE<std::int32_t>(p + 4 * k) * scale[k] + offset[k] - origin[k]);
    }
    set.Add(local);
  }
  auto col = [&](int f) -> double* { return set.mutable_attribute(column[f]).data(); };
  double* intensity = col(kIntensity);
  double* return_number = col(kReturnNumber);
  double* number_of_returns = col(kNumberOfReturns);
  double* scan_direction = col(kScanDirection);
  double* edge = col(kEdgeOfFlightLine);
  double* classification = col(kClassification);
  double* synthetic = col(kSynthetic);
  double* key_point = col(kKeyPoint);
  double* withheld = col(kWithheld);
  double* user_data = col(kUserData);
  double* source_id = col(kPointSourceId);
  double* overlap = extended ? col(kOverlap) : nullptr;
  double* channel = extended ? col(kScannerChannel) : nullptr;
  double* angle = extended ? col(kScanAngle) : col(kScanAngleRank);
  double* gps = HasGpsTime(format) ? col(kGpsTime) : nullptr;
  double* red = rgb ? col(kRed) : nullptr;
  double* green = rgb ? col(kGreen) : nullptr;
  double* blue = rgb ? col(kBlue) : nullptr;
  double* nir = format == 8 ? col(kNir) : nullptr;
  // 16-bit colour fields often hold 8-bit values; scale down only when they use the range.
  const bool wide_range = max_color > 255;
  Rgba* colors = rgb ? set.mutable_colors().data() : nullptr;

  ReadProgress progress(ctx);
  for (std::size_t i = 0; i < n; ++i) {
    if ((i & 0x3FFF) == 0 && !progress.Update(point_offset + i * record_length)) {
      return CancelledRead(ctx.name);
    }
    const std::uint8_t* p = base + i * record_length;
    intensity[i] = LoadLE<std::uint16_t>(p + 12);
    const std::uint8_t bits = p[14];
    if (extended) {
      const std::uint8_t flags = p[15];
      return_number[i] = bits & 0x0F;
      number_of_returns[i] = bits >> 4;
      synthetic[i] = flags & 1;
      key_point[i] = (flags >> 1) & 1;
      withheld[i] = (flags >> 2) & 1;
      overlap[i] = (flags >> 3) & 1;
      channel[i] = (flags >> 4) & 3;
      scan_direction[i] = (flags >> 6) & 1;
      edge[i] = flags >> 7;
      classification[i] = p[16];
      user_data[i] = p[17];
      angle[i] = LoadLE<std::int16_t>(p + 18);
      source_id[i] = LoadLE<std::uint16_t>(p + 20);
    } else {
      const std::uint8_t cls = p[15];
      return_number[i] = bits & 7;
      number_of_returns[i] = (bits >> 3) & 7;
      scan_direction[i] = (bits >> 6) & 1;
      edge[i] = bits >> 7;
      classification[i] = cls & 0x1F;
      synthetic[i] = (cls >> 5) & 1;
      key_point[i] = (cls >> 6) & 1;
      withheld[i] = cls >> 7;
      angle[i] = static_cast<std::int8_t>(p[16]);
      user_data[i] = p[17];
      source_id[i] = LoadLE<std::uint16_t>(p + 18);
    }
    if (gps != nullptr) gps[i] = LoadLE<double>(p + gps_offset);
    if (rgb) {
      const std::uint16_t r = LoadLE<std::uint16_t>(p + rgb_offset);
      const std::uint16_t g = LoadLE<std::uint16_t>(p + rgb_offset + 2);
      const std::uint16_t bl = LoadLE<std::uint16_t>(p + rgb_offset + 4);
      red[i] = r;
      green[i] = g;
      blue[i] = bl;
      colors[i] = Rgba{NarrowColor(r, wide_range), NarrowColor(g, wide_range),
                       NarrowColor(bl, wide_range), 255};
    }
    if (nir != nullptr) nir[i] = LoadLE<std::uint16_t>(p + 36);
  }
  return set;
}

absl::StatusOr<std::string> WriteLas(const PointSet& set, const Interrupter* interrupter,
                                     LasQuantization* quantization) {
  const auto& meta = set.metadata();
  const std::vector<Slot> slots = LiveSlots(set);
  const int gps_index = set.FindAttribute("gps_time");
  std::int64_t value;
  int format = set.has_colors() ? (gps_index >= 0 ? 3 : 2) : (gps_index >= 0 ? 1 : 0);
  int minor = 2;
  if (ParseMetaInt(meta, "las.point_format", &value) && value >= 0 && value <= 10 &&
      MinRecordLength(static_cast<int>(value)) > 0) {
    format = static_cast<int>(value);
    if (auto it = meta.find("las.version"); it != meta.end() && it->second.size() == 3 &&
                                            it->second[0] == '1' && it->second[1] == '.' &&
                                            it->second[2] >= '0' && it->second[2] <= '4') {
      minor = it->second[2] - '0';
    }
  }
  if (IsExtended(format)) minor = 4;
  const std::size_t header_size = minor >= 4 ? kHeader14 : (minor == 3 ? kHeader13 : kHeader12);
  const std::size_t record_length = MinRecordLength(format);

  // World coordinates, quantised with the scale and offset.
  absl::StatusOr<LasQuantization> chosen = ChooseQuantization(set, slots, interrupter);
  if (!chosen.ok()) return chosen.status();
  const LasQuantization& q = *chosen;
  if (quantization != nullptr) *quantization = q;
  const double* scale = q.scale.data();
  const double* offset = q.offset.data();

  // Variable length records from the source file.
  std::string vlrs, evlrs;
  std::uint32_t vlr_count = 0, evlr_count = 0;
  if (auto it = meta.find("las.vlrs"); it != meta.end() && Base64Decode(it->second, &vlrs)) {
    if (ParseMetaInt(meta, "las.vlr_count", &value) && value > 0 && value < (1ll << 32)) {
      vlr_count = static_cast<std::uint32_t>(value);
    } else {
      vlrs.clear();
    }
  }
  if (minor >= 4) {
    if (auto it = meta.find("las.evlrs"); it != meta.end() && Base64Decode(it->second, &evlrs)) {
      if (ParseMetaInt(meta, "las.evlr_count", &value) && value > 0 && value < (1ll << 32)) {
        evlr_count = static_cast<std::uint32_t>(value);
      } else {
        evlrs.clear();
      }
    }
  }
  if (header_size + vlrs.size() > 0xFFFFFFFFull) vlrs.clear(), vlr_count = 0;

  std::string out(header_size, '\0');
  auto put = [&](std::size_t at, auto v) { std::memcpy(out.data() + at, &v, sizeof(v)); };
  std::memcpy(out.data(), "LASF", 4);
  if (ParseMetaInt(meta, "las.file_source_id", &value)) put(4, static_cast<std::uint16_t>(value));
  if (ParseMetaInt(meta, "las.global_encoding", &value) && minor >= 2) {
    put(6, static_cast<std::uint16_t>(value));
  } else if (minor >= 4) {
    put(6, static_cast<std::uint16_t>(1u << 4));  // WKT coordinate system
  }
  if (auto it = meta.find("las.guid"); it != meta.end()) {
    FromHex(it->second, reinterpret_cast<std::uint8_t*>(out.data() + 8), 16);
  }
  out[24] = 1;
  out[25] = static_cast<char>(minor);
  auto put_string = [&](std::size_t at, const std::string& key, std::string_view fallback) {
    auto it = meta.find(key);
    const std::string s = it != meta.end() ? it->second : std::string(fallback);
    std::memcpy(out.data() + at, s.data(), std::min<std::size_t>(s.size(), 31));
  };
  put_string(26, "las.system_id", "scanclean");
  put_string(58, "las.software", "scanclean");
  if (ParseMetaInt(meta, "las.creation_day", &value)) put(90, static_cast<std::uint16_t>(value));
  if (ParseMetaInt(meta, "las.creation_year", &value)) put(92, static_cast<std::uint16_t>(value));
  put(94, static_cast<std::uint16_t>(header_size));
  put(96, static_cast<std::uint32_t>(header_size + vlrs.size()));
  put(100, vlr_count);
  out[104] = static_cast<char>(format);
  put(105, static_cast<std::uint16_t>(record_length));
  for (int k = 0; k < 3; ++k) {
    put(131 + 8 * k, scale[k]);
    put(155 + 8 * k, offset[k]);
  }
  out += vlrs;

  // Points.
  std::array<int, kFieldCount> column;
  for (int f = 0; f < kFieldCount; ++f) column[f] = set.FindAttribute(kFields[f].name);
  auto get = [&](int f, Slot s, double fallback) {
    return column[f] >= 0 ? set.attribute(column[f])[s] : fallback;
  };
  auto u8 = [](double v, unsigned mask) {
    return static_cast<std::uint8_t>(static_cast<unsigned>(QuantizeToType(ScalarType::kUInt8, v)) &
                                     mask);
  };
  const bool extended = IsExtended(format);
  const std::size_t gps_offset = extended ? 22 : 20;
  const std::size_t rgb_offset = extended ? 30 : (format == 2 ? 20 : 28);
  const std::size_t data_start = out.size();
  out.resize(data_start + record_length * slots.size());
  std::array<std::uint64_t, 15> by_return{};
  double qlo[3] = {0, 0, 0}, qhi[3] = {0, 0, 0};
  WriteProgress progress(interrupter, slots.size());
  for (std::size_t i = 0; i < slots.size(); ++i) {
    if (!progress.Update(i)) return absl::CancelledError("write cancelled");
    const Slot s = slots[i];
    std::uint8_t* p = reinterpret_cast<std::uint8_t*>(out.data()) + data_start + i * record_length;
    const Eigen::Vector3i cell = Quantize(set, s, q);
    for (int k = 0; k < 3; ++k) {
      std::memcpy(p + 4 * k, &cell[k], 4);
      const double back = cell[k] * scale[k] + offset[k];
      qlo[k] = i == 0 ? back : std::min(qlo[k], back);
      qhi[k] = i == 0 ? back : std::max(qhi[k], back);
    }
    StoreScalar(ScalarType::kUInt16, get(kIntensity, s, 0), p + 12);
    const std::uint8_t ret = u8(get(kReturnNumber, s, 1), extended ? 15 : 7);
    const std::uint8_t nret = u8(get(kNumberOfReturns, s, 1), extended ? 15 : 7);
    if (ret >= 1 && ret <= 15) ++by_return[ret - 1];
    const std::uint8_t dir = u8(get(kScanDirection, s, 0), 1);
    const std::uint8_t edge = u8(get(kEdgeOfFlightLine, s, 0), 1);
    const std::uint8_t flags = u8(get(kSynthetic, s, 0), 1) | (u8(get(kKeyPoint, s, 0), 1) << 1) |
                               (u8(get(kWithheld, s, 0), 1) << 2);
    if (extended) {
      p[14] = static_cast<std::uint8_t>(ret | (nret << 4));
      p[15] = static_cast<std::uint8_t>(flags | (u8(get(kOverlap, s, 0), 1) << 3) |
                                        (u8(get(kScannerChannel, s, 0), 3) << 4) | (dir << 6) |
                                        (edge << 7));
      p[16] = u8(get(kClassification, s, 0), 0xFF);
      p[17] = u8(get(kUserData, s, 0), 0xFF);
      const double rank = get(kScanAngleRank, s, 0);
      StoreScalar(ScalarType::kInt16, get(kScanAngle, s, rank / 0.006), p + 18);
      StoreScalar(ScalarType::kUInt16, get(kPointSourceId, s, 0), p + 20);
    } else {
      p[14] = static_cast<std::uint8_t>(ret | (nret << 3) | (dir << 6) | (edge << 7));
      p[15] = static_cast<std::uint8_t>(u8(get(kClassification, s, 0), 0x1F) | (flags << 5));
      const double angle = get(kScanAngle, s, 0) * 0.006;
      StoreScalar(ScalarType::kInt8, get(kScanAngleRank, s, angle), p + 16);
      p[17] = u8(get(kUserData, s, 0), 0xFF);
      StoreScalar(ScalarType::kUInt16, get(kPointSourceId, s, 0), p + 18);
    }
    if (HasGpsTime(format)) StoreScalar(ScalarType::kFloat64, get(kGpsTime, s, 0), p + gps_offset);
    if (HasRgb(format)) {
      const Rgba c = set.has_colors() ? set.colors()[s] : Rgba{};
      StoreScalar(ScalarType::kUInt16, get(kRed, s, c.r * 257.0), p + rgb_offset);
      StoreScalar(ScalarType::kUInt16, get(kGreen, s, c.g * 257.0), p + rgb_offset + 2);
      StoreScalar(ScalarType::kUInt16, get(kBlue, s, c.b * 257.0), p + rgb_offset + 4);
    }
    if (format == 8) StoreScalar(ScalarType::kUInt16, get(kNir, s, 0), p + 36);
  }
  const std::uint64_t n = slots.size();
  if (!extended && n <= 0xFFFFFFFFull) {
    put(107, static_cast<std::uint32_t>(n));
    for (int r = 0; r < 5; ++r) put(111 + 4 * r, static_cast<std::uint32_t>(by_return[r]));
  }
  for (int k = 0; k < 3; ++k) {
    put(179 + 16 * k, qhi[k]);
    put(187 + 16 * k, qlo[k]);
  }
  if (minor >= 4) {
    put(235, static_cast<std::uint64_t>(evlr_count > 0 ? out.size() : 0));
    put(243, evlr_count);
    put(247, n);
    for (int r = 0; r < 15; ++r) put(255 + 8 * r, by_return[r]);
    out += evlrs;
  }
  ReportProgress(interrupter, "write", 1.0);
  return out;
}

}  // namespace scanclean::io_internal
