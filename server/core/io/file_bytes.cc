#include "server/core/io/file_bytes.h"

#include <cerrno>
#include <cstdio>
#include <filesystem>
#include <system_error>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"

namespace scanclean {

absl::Status FileSystemError(std::string_view path, std::string_view what, int errnum) {
  // ErrnoToStatus appends ": <strerror(errnum)>" itself.
  return absl::ErrnoToStatus(errnum, absl::StrCat(AbslView(path), ": ", AbslView(what)));
}

absl::Status ReadFileBytes(const std::string& path, std::uint64_t max_bytes, std::string* bytes) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": is a directory, not a point file"));
  }
  std::FILE* file = std::fopen(path.c_str(), "rb");
  if (file == nullptr) {
    const int err = errno;
    if (err == ENOENT) return absl::NotFoundError(absl::StrCat(path, ": no such file"));
    return FileSystemError(path, "cannot open", err);
  }
  struct Closer {
    std::FILE* f;
    ~Closer() { std::fclose(f); }
  } closer{file};
  if (std::fseek(file, 0, SEEK_END) != 0) return FileSystemError(path, "cannot seek", errno);
  const long size = std::ftell(file);
  if (size < 0) return FileSystemError(path, "cannot tell its size", errno);
  if (static_cast<std::uint64_t>(size) > max_bytes) {
    return absl::ResourceExhaustedError(
        absl::StrCat(path, ": file has ", size, " bytes, more than the limit of ", max_bytes));
  }
  std::rewind(file);
  bytes->resize(static_cast<std::size_t>(size));
  if (size > 0 && std::fread(bytes->data(), 1, bytes->size(), file) != bytes->size()) {
    return FileSystemError(path, "read failed", std::ferror(file) ? errno : EIO);
  }
  return absl::OkStatus();
}

absl::Status WriteFileBytes(const std::string& path, std::string_view bytes) {
  if (absl::Status s = CheckWritable(path); !s.ok()) return s;
  const std::string temp = path + ".part";
  std::FILE* file = std::fopen(temp.c_str(), "wb");
  if (file == nullptr) return FileSystemError(path, "cannot create", errno);
  int err = 0;
  if (std::fwrite(bytes.data(), 1, bytes.size(), file) != bytes.size()) err = errno;
  if (std::fclose(file) != 0 && err == 0) err = errno;
  if (err == 0 && std::rename(temp.c_str(), path.c_str()) != 0) err = errno;
  if (err != 0) {
    std::remove(temp.c_str());
    return FileSystemError(path, "write failed", err);
  }
  return absl::OkStatus();
}

absl::Status CheckWritable(const std::string& path) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) {
    return FileSystemError(path, "cannot create", EISDIR);
  }
  std::filesystem::path dir = std::filesystem::path(path).parent_path();
  if (dir.empty()) dir = ".";
  if (!std::filesystem::exists(dir, ec)) return FileSystemError(path, "cannot create", ENOENT);
  if (!std::filesystem::is_directory(dir, ec)) {
    return FileSystemError(path, "cannot create", ENOTDIR);
  }
  return absl::OkStatus();
}

}  // namespace scanclean
