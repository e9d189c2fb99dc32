// Basic value types shared by every layer: point ids, colours and scalar attribute types.
#ifndef SCANCLEAN_SERVER_CORE_TYPES_H_
#define SCANCLEAN_SERVER_CORE_TYPES_H_

#include <cstdint>
#include <limits>
#include <string>
#include <string_view>

namespace scanclean {

// A point's identity within one session. Unique, stable across edits, never reused for a
// different point (undo restores a removed point under its own id).
using PointId = std::uint32_t;
inline constexpr PointId kInvalidPointId = std::numeric_limits<PointId>::max();

// Index of a point's row in the PointSet columns. Slots move on compaction; ids do not.
using Slot = std::uint32_t;
inline constexpr Slot kNoSlot = std::numeric_limits<Slot>::max();

// 8-bit RGBA colour.
struct Rgba {
  std::uint8_t r = 255;
  std::uint8_t g = 255;
  std::uint8_t b = 255;
  std::uint8_t a = 255;
  friend bool operator==(const Rgba&, const Rgba&) = default;
};

// The storage type an extra per-point scalar had in its source file. Values are held as
// double in memory (exact for every type but 64-bit integers beyond 2^53) and written back in
// this type on export.
enum class ScalarType : std::uint8_t {
  kInt8,
  kUInt8,
  kInt16,
  kUInt16,
  kInt32,
  kUInt32,
  kInt64,
  kUInt64,
  kFloat32,
  kFloat64,
};

// Size in bytes of one value of `type`.
int ScalarTypeSize(ScalarType type);
// Canonical lower-case name ("uint8", "float32", ...).
std::string_view ScalarTypeName(ScalarType type);
// Parses a canonical name; returns false when unknown.
bool ParseScalarTypeName(std::string_view name, ScalarType* type);

// Name and storage type of one extra per-point scalar column.
struct AttributeSpec {
  std::string name;
  ScalarType type = ScalarType::kFloat32;
  friend bool operator==(const AttributeSpec&, const AttributeSpec&) = default;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_TYPES_H_
