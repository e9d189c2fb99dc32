// Reading and writing point files: PLY, PCD, LAS, XYZ/CSV text and OBJ vertices.
#ifndef SCANCLEAN_SERVER_CORE_IO_POINT_FILE_H_
#define SCANCLEAN_SERVER_CORE_IO_POINT_FILE_H_

#include <cstdint>
#include <span>
#include <string>
#include <string_view>

#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/point_set.h"

namespace scanclean {

enum class PointFormat { kUnknown, kPly, kPcd, kLas, kXyz, kObj };

// Format from a file name's extension (.ply .pcd .las .xyz .txt .csv .pts .obj); kUnknown
// otherwise.
PointFormat FormatFromPath(std::string_view path);
std::string_view FormatName(PointFormat format);

// Limits that keep a reader from trusting a header: no allocation is sized from a count
// before the bytes behind it are known to exist, and nothing larger than these is accepted.
struct ReadLimits {
  std::uint64_t max_points = 500'000'000;  // points per file
  std::uint64_t max_bytes = 64ull << 30;   // bytes of input
  int max_attributes = 64;                 // extra per-point scalars
};

// What a reader reports besides the points.
struct ReadReport {
  std::uint64_t points_in_file = 0;   // as the header states (all points, valid or not)
  std::uint64_t dropped_invalid = 0;  // NaN/inf points dropped (organised clouds)
  std::string format_detail;          // e.g. "ply binary_little_endian", "las 1.2 pdf 3"
};

struct ReadOptions {
  ReadLimits limits;
  // Format override; kUnknown picks by extension (then by content sniffing for buffers).
  PointFormat format = PointFormat::kUnknown;
  // Formats other than PCD reject points with a NaN/inf coordinate (an error naming the
  // point); set this to drop and count them in ReadReport::dropped_invalid instead. PCD always
  // drops them (organised clouds mark missing pixels that way).
  bool drop_invalid_points = false;
};

// Reads a whole file. Errors are InvalidArgument (malformed), ResourceExhausted (over a
// limit), NotFound (no such file), Cancelled; the message names the file and the byte offset
// or line where the problem is, and what is wrong. Points come with fresh ids 0..n-1 in file
// order; NaN points of organised clouds are dropped and counted.
absl::StatusOr<PointSet> ReadPointFile(const std::string& path, const ReadOptions& options = {},
                                       ReadReport* report = nullptr,
                                       const Interrupter* interrupter = nullptr);
// Same, from bytes in memory; `name` is used in messages and for the extension.
absl::StatusOr<PointSet> ReadPointBuffer(std::span<const std::uint8_t> bytes, std::string_view name,
                                         const ReadOptions& options = {},
                                         ReadReport* report = nullptr,
                                         const Interrupter* interrupter = nullptr);

struct WriteOptions {
  PointFormat format = PointFormat::kUnknown;  // kUnknown: by extension
  bool binary = true;                          // PLY/PCD: binary (little endian) or ascii
};

// Writes the live points of `set` (world coordinates = origin + position) with every column
// and attribute it has. LAS keeps scale/offset from metadata when present.
absl::Status WritePointFile(const PointSet& set, const std::string& path,
                            const WriteOptions& options = {},
                            const Interrupter* interrupter = nullptr);
// Same, into memory.
absl::StatusOr<std::string> WritePointBuffer(const PointSet& set, PointFormat format,
                                             const WriteOptions& options = {},
                                             const Interrupter* interrupter = nullptr);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_IO_POINT_FILE_H_
