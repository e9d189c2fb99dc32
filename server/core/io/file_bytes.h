// Whole files in and out, with the errors every command reports the same way: the path, what
// failed and the system's reason, under the status code that matches errno (NotFound for a
// missing file or directory, PermissionDenied, ResourceExhausted for a full disk, ...).
#ifndef SCANCLEAN_SERVER_CORE_IO_FILE_BYTES_H_
#define SCANCLEAN_SERVER_CORE_IO_FILE_BYTES_H_

#include <cstdint>
#include <string>
#include <string_view>

#include "absl/status/status.h"

namespace scanclean {

// "<path>: <what>: <strerror(errnum)>" with the code absl gives errnum.
absl::Status FileSystemError(std::string_view path, std::string_view what, int errnum);

// Reads the regular file at `path` into `bytes`. A directory is an InvalidArgument; a file of
// more than `max_bytes` a ResourceExhausted, found before anything is read.
absl::Status ReadFileBytes(const std::string& path, std::uint64_t max_bytes, std::string* bytes);

// Writes `bytes` to `path` through a temporary file next to it (`path` + ".part") that is
// renamed at the end, so that `path` is complete or untouched.
absl::Status WriteFileBytes(const std::string& path, std::string_view bytes);

// Checks that a file can be created at `path`: its directory exists and `path` is not a
// directory. The same errors WriteFileBytes would give, before any work is done.
absl::Status CheckWritable(const std::string& path);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_IO_FILE_BYTES_H_
