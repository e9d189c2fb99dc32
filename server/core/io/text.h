// Reader and writer of XYZ/CSV text columns and OBJ vertices. Internal to the io module; use
// point_file.h.
#ifndef SCANCLEAN_SERVER_CORE_IO_TEXT_H_
#define SCANCLEAN_SERVER_CORE_IO_TEXT_H_

#include <string>

#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/io/io_util.h"
#include "server/core/io/point_file.h"
#include "server/core/point_set.h"

namespace scanclean::io_internal {

absl::StatusOr<PointSet> ReadXyz(const ReadContext& ctx);
absl::StatusOr<PointSet> ReadObj(const ReadContext& ctx);
// `separator` is ' ' or ','.
absl::StatusOr<std::string> WriteXyz(const PointSet& set, char separator,
                                     const Interrupter* interrupter);
// `v x y z [r g b]` lines (colours as 0..1) and `vn` lines when the set has normals.
absl::StatusOr<std::string> WriteObj(const PointSet& set, const Interrupter* interrupter);

}  // namespace scanclean::io_internal

#endif  // SCANCLEAN_SERVER_CORE_IO_TEXT_H_
