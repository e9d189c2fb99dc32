// Reading and writing point files: PLY, PCD, LAS, XYZ/CSV text and OBJ vertices.
#ifndef SCANCLEAN_SERVER_CORE_IO_POINT_FILE_H_
#define SCANCLEAN_SERVER_CORE_IO_POINT_FILE_H_

#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/point_set.h"

namespace scanclean {

enum class PointFormat { kUnknown, kPly, kPcd, kLas, kXyz, kObj };

// Format from a file name's extension (.ply .pcd .las .xyz .txt .csv .pts .obj); kUnknown
// otherwise. The extensions, as one line for messages: ".ply .pcd .las .xyz .txt .csv .pts .obj".
PointFormat FormatFromPath(std::string_view path);
std::string_view FormatName(PointFormat format);
std::string_view KnownExtensions();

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
  // What the file holds that the reader did not use but the user should hear about, e.g.
  // bytes after the last element a binary PLY header declares. One sentence each.
  std::vector<std::string> warnings;
};

struct ReadOptions {
  ReadLimits limits;
  // Format override; kUnknown picks by extension. A name without a known extension is read
  // when its first bytes carry a format's signature (`ply`, `LASF`, a PCD header); anything
  // else is an InvalidArgument naming the extension.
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

// How a LAS file holds its coordinates: world = offset + scale * integer, per axis.
struct LasQuantization {
  Eigen::Vector3d scale = Eigen::Vector3d::Zero();
  Eigen::Vector3d offset = Eigen::Vector3d::Zero();
  // Kept from the LAS file the points came from (metadata las.scale, las.offset), rather
  // than chosen from the data's extent and spacing.
  bool from_source = false;
  // Distinct positions of the set that share one LAS position after quantisation (0 unless
  // points lie closer than the finest scale that the extent leaves to 32-bit integers, or
  // than the source's scale).
  std::uint64_t merged_positions = 0;
};

// What a writer reports besides the bytes.
struct WriteReport {
  std::string format_detail;  // e.g. "ply binary_little_endian", "las 1.2 pdf 3"
  std::uint64_t points = 0;
  std::optional<LasQuantization> las;  // LAS only
};

// Writes the live points of `set` (world coordinates = origin + position) with every column
// and attribute it has, each under a name of its own (docs/formats.md). LAS keeps scale and
// offset from metadata when present and otherwise chooses them from the data (see
// LasQuantization). The file appears complete or not at all (written next to `path` and
// renamed). File system errors carry the errno text and the matching code (NotFound for a
// missing directory, PermissionDenied, ...).
absl::Status WritePointFile(const PointSet& set, const std::string& path,
                            const WriteOptions& options = {},
                            const Interrupter* interrupter = nullptr,
                            WriteReport* report = nullptr);
// Same, into memory.
absl::StatusOr<std::string> WritePointBuffer(const PointSet& set, PointFormat format,
                                             const WriteOptions& options = {},
                                             const Interrupter* interrupter = nullptr,
                                             WriteReport* report = nullptr);

// Checks, before any work is done, that a point file can be written at `path`: a known
// extension, an existing directory to hold it, and no directory of that name. The errors
// are those WritePointFile would give later.
absl::Status CheckOutputPath(const std::string& path);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_IO_POINT_FILE_H_
