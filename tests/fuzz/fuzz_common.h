// Shared body of the format fuzz targets: read under small limits and, when that succeeds,
// write the points back in the same format and read them again.
#ifndef SCANCLEAN_TESTS_FUZZ_FUZZ_COMMON_H_
#define SCANCLEAN_TESTS_FUZZ_FUZZ_COMMON_H_

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <span>
#include <string>

#include "server/core/io/point_file.h"

namespace scanclean::fuzz {

inline int RunReadTarget(const std::uint8_t* data, std::size_t size, PointFormat format,
                         const char* name) {
  ReadOptions options;
  options.format = format;
  options.limits.max_points = 100'000;
  options.limits.max_bytes = 4u << 20;
  options.limits.max_attributes = 16;
  options.drop_invalid_points = (size % 2) == 1;
  ReadReport report;
  absl::StatusOr<PointSet> set =
      ReadPointBuffer(std::span<const std::uint8_t>(data, size), name, options, &report);
  if (std::getenv("SCANCLEAN_FUZZ_VERBOSE") != nullptr) {
    std::fprintf(stderr, "%zu bytes: %s\n", size,
                 set.ok()
                     ? (std::to_string(set->size()) + " points, " + report.format_detail).c_str()
                     : std::string(set.status().message()).c_str());
  }
  if (!set.ok()) {
    // Errors must be one of the documented kinds.
    const absl::StatusCode code = set.status().code();
    if (code != absl::StatusCode::kInvalidArgument &&
        code != absl::StatusCode::kResourceExhausted) {
      std::abort();
    }
    return 0;
  }
  if (set->size() + report.dropped_invalid > report.points_in_file && format != PointFormat::kXyz) {
    std::abort();
  }
  WriteOptions write;
  write.binary = (size % 3) != 0;
  absl::StatusOr<std::string> bytes = WritePointBuffer(*set, format, write);
  if (!bytes.ok()) return 0;  // e.g. an attribute name the format cannot carry
  absl::StatusOr<PointSet> again =
      ReadPointBuffer(std::span<const std::uint8_t>(
                          reinterpret_cast<const std::uint8_t*>(bytes->data()), bytes->size()),
                      name, options);
  if (!again.ok() && again.status().code() != absl::StatusCode::kResourceExhausted) std::abort();
  if (again.ok() && again->size() != set->size()) std::abort();
  return 0;
}

}  // namespace scanclean::fuzz

#endif  // SCANCLEAN_TESTS_FUZZ_FUZZ_COMMON_H_
