// Reader and writer of LAS 1.2-1.4 point data formats 0-3 and 6-8. Internal to the io module; use
// point_file.h.
#ifndef SCANCLEAN_SERVER_CORE_IO_LAS_H_
#define SCANCLEAN_SERVER_CORE_IO_LAS_H_

#include <string>

#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/io/io_util.h"
#include "server/core/io/point_file.h"
#include "server/core/point_set.h"

namespace scanclean::io_internal {

absl::StatusOr<PointSet> ReadLas(const ReadContext& ctx);
// `quantization` (may be null) receives the scale and offset used (see LasQuantization).
absl::StatusOr<std::string> WriteLas(const PointSet& set, const Interrupter* interrupter,
                                     LasQuantization* quantization);

}  // namespace scanclean::io_internal

#endif  // SCANCLEAN_SERVER_CORE_IO_LAS_H_
