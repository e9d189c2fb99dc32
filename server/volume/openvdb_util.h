// Shared by the volume layer's sources (never included outside server/volume): OpenVDB's
// one-time initialisation and the conversion of its exceptions to absl::Status.
#ifndef SCANCLEAN_SERVER_VOLUME_OPENVDB_UTIL_H_
#define SCANCLEAN_SERVER_VOLUME_OPENVDB_UTIL_H_

#include <openvdb/Exceptions.h>
#include <openvdb/openvdb.h>

#include <exception>
#include <mutex>
#include <new>
#include <string_view>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"

namespace scanclean::volume_internal {

// openvdb::initialize() once per process (it registers the grid types; thread-safe here).
inline void InitializeOpenVdb() {
  static std::once_flag once;
  std::call_once(once, [] { openvdb::initialize(); });
}

// Runs `fn` (returning absl::Status), turning the exceptions OpenVDB and the standard library
// may throw into a status: bad_alloc -> ResourceExhausted, anything else -> Internal, both
// naming `what`. The one place where the volume layer catches.
template <typename Fn>
absl::Status Guarded(std::string_view what, Fn&& fn) {
  try {
    return fn();
  } catch (const std::bad_alloc&) {
    return absl::ResourceExhaustedError(absl::StrCat(AbslView(what), ": out of memory"));
  } catch (const openvdb::Exception& e) {
    return absl::InternalError(absl::StrCat(AbslView(what), ": OpenVDB: ", e.what()));
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat(AbslView(what), ": ", e.what()));
  }
}

}  // namespace scanclean::volume_internal

#endif  // SCANCLEAN_SERVER_VOLUME_OPENVDB_UTIL_H_
