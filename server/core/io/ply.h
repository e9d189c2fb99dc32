// Reader and writer of PLY (ascii, binary little/big endian) vertices. Internal to the io module;
// use point_file.h.
#ifndef SCANCLEAN_SERVER_CORE_IO_PLY_H_
#define SCANCLEAN_SERVER_CORE_IO_PLY_H_

#include <string>

#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/io/io_util.h"
#include "server/core/io/point_file.h"
#include "server/core/point_set.h"

namespace scanclean::io_internal {

absl::StatusOr<PointSet> ReadPly(const ReadContext& ctx);
// Binary little endian or ascii.
absl::StatusOr<std::string> WritePly(const PointSet& set, bool binary,
                                     const Interrupter* interrupter);

}  // namespace scanclean::io_internal

#endif  // SCANCLEAN_SERVER_CORE_IO_PLY_H_
