// Reader and writer of PCD v0.7 (ascii, binary, binary_compressed) clouds. Internal to the io
// module; use point_file.h.
#ifndef SCANCLEAN_SERVER_CORE_IO_PCD_H_
#define SCANCLEAN_SERVER_CORE_IO_PCD_H_

#include <string>

#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/io/io_util.h"
#include "server/core/io/point_file.h"
#include "server/core/point_set.h"

namespace scanclean::io_internal {

absl::StatusOr<PointSet> ReadPcd(const ReadContext& ctx);
// DATA binary or ascii.
absl::StatusOr<std::string> WritePcd(const PointSet& set, bool binary,
                                     const Interrupter* interrupter);

}  // namespace scanclean::io_internal

#endif  // SCANCLEAN_SERVER_CORE_IO_PCD_H_
