// Internal pieces shared by the point file readers and writers: error messages that name the
// file and position, bounded byte access, scalar decoding, a fast text scanner and the builder
// that turns parsed columns into a PointSet with a well-chosen origin. Not a public API.
#ifndef SCANCLEAN_SERVER_CORE_IO_IO_UTIL_H_
#define SCANCLEAN_SERVER_CORE_IO_IO_UTIL_H_

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/io/point_file.h"
#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean::io_internal {

// Input handed to one format reader.
struct ReadContext {
  std::span<const std::uint8_t> bytes;
  std::string_view name;  // for messages
  const ReadOptions* options = nullptr;
  ReadReport* report = nullptr;  // never null inside readers
  const Interrupter* interrupter = nullptr;
};

// --- Errors ---------------------------------------------------------------------------------
// "<name>: byte <offset>: <what>" as InvalidArgument.
absl::Status ErrorAtByte(std::string_view name, std::uint64_t offset, std::string_view what);
// "<name>: line <line>: <what>" as InvalidArgument.
absl::Status ErrorAtLine(std::string_view name, std::uint64_t line, std::string_view what);
// "<name>: <what>" as ResourceExhausted.
absl::Status LimitError(std::string_view name, std::string_view what);
// "<name>: <what>" as InvalidArgument.
absl::Status FileError(std::string_view name, std::string_view what);
// "<name>: read cancelled" as Cancelled.
absl::Status CancelledRead(std::string_view name);

// Checks a point count from a header against the limits (ResourceExhausted).
absl::Status CheckPointCount(const ReadContext& ctx, std::uint64_t count);
// Checks the number of extra attributes against the limits (ResourceExhausted).
absl::Status CheckAttributeCount(const ReadContext& ctx, std::size_t count);

// Polls cancellation and reports progress every few MB of input; cheap to call per record.
class ReadProgress {
 public:
  ReadProgress(const ReadContext& ctx, std::string_view stage = "read")
      : ctx_(ctx), stage_(stage), next_(kStep) {}
  // `position` is the current byte offset into the input. Returns false when cancelled.
  bool Update(std::uint64_t position) {
    if (position < next_) return true;
    next_ = position + kStep;
    if (WasCancelled(ctx_.interrupter)) return false;
    const double total = static_cast<double>(ctx_.bytes.size());
    ReportProgress(ctx_.interrupter, stage_, total > 0 ? position / total : 1.0);
    return true;
  }
  static constexpr std::uint64_t kStep = 4u << 20;

 private:
  const ReadContext& ctx_;
  std::string_view stage_;
  std::uint64_t next_;
};

// Same for writers, counted in points.
class WriteProgress {
 public:
  WriteProgress(const Interrupter* interrupter, std::size_t total)
      : interrupter_(interrupter), total_(total) {}
  // Returns false when cancelled; polls every 64K points.
  bool Update(std::size_t done) {
    if ((done & 0xFFFF) != 0) return true;
    if (WasCancelled(interrupter_)) return false;
    ReportProgress(interrupter_, "write", total_ == 0 ? 1.0 : static_cast<double>(done) / total_);
    return true;
  }

 private:
  const Interrupter* interrupter_;
  std::size_t total_;
};

// --- Scalars --------------------------------------------------------------------------------
inline bool HostIsLittleEndian() {
  const std::uint16_t probe = 1;
  std::uint8_t first;
  std::memcpy(&first, &probe, 1);
  return first == 1;
}

template <typename T>
inline T LoadLE(const std::uint8_t* p) {
  T value;
  std::memcpy(&value, p, sizeof(T));
  return value;
}

// Decodes one value of `type` at `p`; `swap` reverses the byte order first.
inline double LoadScalar(ScalarType type, const std::uint8_t* p, bool swap) {
  std::uint8_t tmp[8];
  if (swap) {
    const int n = ScalarTypeSize(type);
    for (int i = 0; i < n; ++i) tmp[i] = p[n - 1 - i];
    p = tmp;
  }
  switch (type) {
    case ScalarType::kInt8:
      return LoadLE<std::int8_t>(p);
    case ScalarType::kUInt8:
      return LoadLE<std::uint8_t>(p);
    case ScalarType::kInt16:
      return LoadLE<std::int16_t>(p);
    case ScalarType::kUInt16:
      return LoadLE<std::uint16_t>(p);
    case ScalarType::kInt32:
      return LoadLE<std::int32_t>(p);
    case ScalarType::kUInt32:
      return LoadLE<std::uint32_t>(p);
    case ScalarType::kInt64:
      return static_cast<double>(LoadLE<std::int64_t>(p));
    case ScalarType::kUInt64:
      return static_cast<double>(LoadLE<std::uint64_t>(p));
    case ScalarType::kFloat32:
      return LoadLE<float>(p);
    case ScalarType::kFloat64:
      return LoadLE<double>(p);
  }
  return 0.0;
}

// Stores `value` converted to `type` at `dst` (little endian; integers saturate and round).
void StoreScalar(ScalarType type, double value, std::uint8_t* dst);
// Same, appended to `out`.
void AppendScalar(ScalarType type, double value, std::string* out);
// Converts `value` to what a `type` column can hold (rounding and saturating integers,
// narrowing float32), so that in-memory values equal what a reader gets back.
double QuantizeToType(ScalarType type, double value);
// Appends `value` as text: shortest round-trip form for floats, plain digits for integers.
void AppendNumber(ScalarType type, double value, std::string* out);
void AppendDouble(double value, std::string* out);
void AppendFloat(float value, std::string* out);
void AppendInt(std::int64_t value, std::string* out);

inline bool IsIntegerType(ScalarType type) {
  return type != ScalarType::kFloat32 && type != ScalarType::kFloat64;
}

// --- Text -----------------------------------------------------------------------------------
// Parses a number at [p, end): optional sign, digits, fraction, exponent, nan/inf. Returns the
// position after it, or nullptr when there is no number there.
const char* ParseDouble(const char* p, const char* end, double* value);

// Splits a header line into whitespace-separated words.
std::vector<std::string_view> SplitWords(std::string_view line);

// Scans whitespace-separated numbers with line counting, for ascii bodies.
class TextScanner {
 public:
  TextScanner(const std::uint8_t* begin, const std::uint8_t* end, std::uint64_t base_offset,
              std::uint64_t first_line)
      : begin_(reinterpret_cast<const char*>(begin)),
        p_(begin_),
        end_(reinterpret_cast<const char*>(end)),
        base_offset_(base_offset),
        line_(first_line) {}

  // Skips spaces, tabs, CR and newlines (counting lines). Returns false at the end.
  bool SkipSpace() {
    while (p_ < end_) {
      const char c = *p_;
      if (c == '\n') {
        ++line_;
      } else if (c != ' ' && c != '\t' && c != '\r' && c != '\f' && c != '\v') {
        return true;
      }
      ++p_;
    }
    return false;
  }
  // Reads the next number (skipping whitespace). False at the end or on a non-number, with
  // `error()` describing it.
  bool Next(double* value) {
    if (!SkipSpace()) {
      error_ = "unexpected end of file";
      return false;
    }
    const char* q = ParseDouble(p_, end_, value);
    if (q == nullptr || (q < end_ && !IsSpace(*q))) {
      error_ = "expected a number, found '" + std::string(Token()) + "'";
      return false;
    }
    p_ = q;
    return true;
  }
  // The token at the current position (up to whitespace, at most 32 chars).
  std::string_view Token() const {
    const char* q = p_;
    while (q < end_ && !IsSpace(*q) && q - p_ < 32) ++q;
    return std::string_view(p_, q - p_);
  }
  std::uint64_t line() const { return line_; }
  std::uint64_t offset() const { return base_offset_ + (p_ - begin_); }
  const std::string& error() const { return error_; }

  static bool IsSpace(char c) {
    return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\f' || c == '\v';
  }

 private:
  const char* begin_;
  const char* p_;
  const char* end_;
  std::uint64_t base_offset_;
  std::uint64_t line_;
  std::string error_;
};

// Reads one header line starting at `*pos` (bounded by `bytes`), without the line end.
// Returns false if no newline is found before `max_len` bytes or the end.
bool ReadHeaderLine(std::span<const std::uint8_t> bytes, std::size_t* pos, std::string_view* line,
                    std::size_t max_len = 1 << 16);

// --- Building the point set -----------------------------------------------------------------
// Parsed columns in world coordinates; `Finish` picks the origin and moves them into a
// PointSet. Readers push to the vectors directly (reserve only after checking counts).
struct PointBuilder {
  std::vector<double> xyz;  // world coordinates, 3 per point
  bool has_normals = false;
  bool has_colors = false;
  bool has_radii = false;
  std::vector<Eigen::Vector3f> normals;
  std::vector<Rgba> colors;
  std::vector<float> radii;
  std::vector<AttributeSpec> specs;
  std::vector<std::vector<double>> attributes;
  std::map<std::string, std::string> metadata;

  std::size_t size() const { return xyz.size() / 3; }
  // Adds an attribute column; InvalidArgument when the name is taken.
  absl::Status AddAttribute(std::string_view file, AttributeSpec spec, int* index);
  // Reserves room for `n` points in every enabled column.
  void Reserve(std::size_t n);
};

// Chooses the origin: per axis, the centre of the bounds rounded to an integer when the data
// lie far from zero compared with their extent (|centre| > 4 * half extent and >= 1), else 0.
Eigen::Vector3d ChooseOrigin(std::span<const double> xyz);

// Same rule from bounds.
Eigen::Vector3d OriginFromBounds(const double lo[3], const double hi[3]);
// Tracks the bounds of valid positions during a first pass over binary records.
struct BoundsPass {
  double lo[3] = {0, 0, 0};
  double hi[3] = {0, 0, 0};
  std::size_t valid = 0;
  void Add(const double* xyz) {
    for (int k = 0; k < 3; ++k) {
      lo[k] = valid == 0 ? xyz[k] : std::min(lo[k], xyz[k]);
      hi[k] = valid == 0 ? xyz[k] : std::max(hi[k], xyz[k]);
    }
    ++valid;
  }
};
// Creates the set with `builder`'s schema (columns, attributes, metadata) and an origin from
// `bounds`, reserved for bounds.valid points; readers then Add points and fill the columns
// directly. InvalidArgument when the bounds are too wide for float32 offsets.
absl::StatusOr<PointSet> MakeDirectSet(std::string_view name, PointBuilder& builder,
                                       const BoundsPass& bounds);

// Builds the PointSet (ids 0..n-1 in order). InvalidArgument when coordinates cannot be held
// as float32 offsets from any origin.
absl::StatusOr<PointSet> FinishPoints(std::string_view name, PointBuilder&& builder);

// True when all three coordinates are finite.
inline bool FiniteXyz(double x, double y, double z) {
  return std::isfinite(x) && std::isfinite(y) && std::isfinite(z);
}

// --- Base64 for binary metadata (LAS VLRs) -----------------------------------------------------
std::string Base64Encode(std::string_view bytes);
bool Base64Decode(std::string_view text, std::string* bytes);

// Slots of the live points of `set`, in slot order.
std::vector<Slot> LiveSlots(const PointSet& set);

// --- 16-bit colour ----------------------------------------------------------------------------
// A 16-bit colour (LAS R G B; PLY ushort red green blue; PCD U2 red green blue) lives in a set
// as the 8-bit colour column, which tools and pictures use, plus uint16 attributes `red`,
// `green`, `blue` (and `alpha`) with the full values, which writers store in the file's
// 16-bit colour fields instead of writing the colour twice.
struct WideColor {
  int red = -1, green = -1, blue = -1;  // attribute indices
  int alpha = -1;                       // or -1
};
// The set's wide colour: a colour column and uint16 attributes red, green and blue.
std::optional<WideColor> FindWideColor(const PointSet& set);
// The uint16 attributes red, green and blue (and alpha), colour column or not.
std::optional<WideColor> FindWideAttributes(const PointSet& set);
// The 8-bit channel of a 16-bit colour value: `value >> 8` when the file uses the 16-bit range
// (`wide_range`: some channel value above 255), else the value itself (many files hold 8-bit
// colours in 16-bit fields).
std::uint8_t NarrowColor(double value, bool wide_range);
// Adds the colour column to `set` (when missing) and fills it from the wide attributes.
void DeriveColors(const WideColor& wide, PointSet* set);

// --- What a writer writes ---------------------------------------------------------------------
// The scale and offset a LAS source left in the set's metadata (las.scale, las.offset).
std::optional<std::pair<Eigen::Vector3d, Eigen::Vector3d>> LasGridFromMetadata(
    const std::map<std::string, std::string>& meta);
// The live slots in slot order, the attributes that get columns of their own (all but the wide
// colour's, when the writer stores it as its colour) under names no other column of the file
// uses, and the world positions.
struct WritePlan {
  std::vector<Slot> slots;
  std::optional<WideColor> wide;             // set when the writer stores the wide colour
  std::vector<int> attributes;               // attribute indices, in order
  std::vector<std::string> attribute_names;  // aligned with `attributes`
  // LAS grid of a LAS source (metadata las.scale, las.offset): positions are written at the
  // source's quantum, so that LAS coordinates come back exactly in every format.
  std::optional<std::pair<Eigen::Vector3d, Eigen::Vector3d>> las_grid;  // scale, offset
  const PointSet* set = nullptr;

  // World coordinates of `slot`.
  Eigen::Vector3d World(Slot slot) const;
  // True when every world coordinate equals its float32 rounding (float32 columns are exact).
  bool WorldExactInFloat32() const;
};
// `taken`: the names of the file's other columns; an attribute whose name is taken (case
// folded when `fold_case`, for text headers) or repeats an earlier one gets the first free
// suffix _2, _3, ...  `wide_as_color`: the writer stores a wide colour in its colour columns.
WritePlan PlanWrite(const PointSet& set, std::vector<std::string> taken, bool fold_case,
                    bool wide_as_color);
// The position type of a PLY/PCD writer: float32 when `source_type` (the file's, from
// metadata) is not float64 and every coordinate is exact in float32, else float64.
ScalarType PositionType(const WritePlan& plan, std::optional<ScalarType> source_type);

// The last columns of a point record, shared by the PLY and PCD writers: the splat radius
// (float32, when the set has radii) and the plan's attributes in their source types. Binary:
// stores them at `dst` and returns the position after them. Ascii: appends " value" each.
std::uint8_t* StoreRadiusAndAttributes(const WritePlan& plan, Slot slot, std::uint8_t* dst);
void AppendRadiusAndAttributes(const WritePlan& plan, Slot slot, std::string* out);

}  // namespace scanclean::io_internal

#endif  // SCANCLEAN_SERVER_CORE_IO_IO_UTIL_H_
