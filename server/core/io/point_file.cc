#include "server/core/io/point_file.h"

#include <cerrno>
#include <cstdio>
#include <cstring>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "server/core/io/io_util.h"
#include "server/core/io/las.h"
#include "server/core/io/pcd.h"
#include "server/core/io/ply.h"
#include "server/core/io/text.h"
#include "server/core/status_util.h"

namespace scanclean {
namespace {

std::string LowerExtension(std::string_view path) {
  const std::size_t slash = path.find_last_of("/\\");
  const std::size_t dot = path.find_last_of('.');
  if (dot == std::string_view::npos || (slash != std::string_view::npos && dot < slash)) return "";
  return absl::AsciiStrToLower(absl::string_view(path.data() + dot + 1, path.size() - dot - 1));
}

bool StartsWith(std::span<const std::uint8_t> bytes, std::string_view prefix) {
  return bytes.size() >= prefix.size() &&
         std::memcmp(bytes.data(), prefix.data(), prefix.size()) == 0;
}

// Guesses the format from the first bytes.
PointFormat Sniff(std::span<const std::uint8_t> bytes) {
  if (StartsWith(bytes, "ply\n") || StartsWith(bytes, "ply\r\n")) return PointFormat::kPly;
  if (StartsWith(bytes, "LASF")) return PointFormat::kLas;
  const std::string_view head(reinterpret_cast<const char*>(bytes.data()),
                              std::min<std::size_t>(bytes.size(), 4096));
  if (head.find("\nFIELDS ") != std::string_view::npos || head.substr(0, 7) == "FIELDS " ||
      head.find("# .PCD") == 0 || head.substr(0, 8) == "VERSION ") {
    return PointFormat::kPcd;
  }
  if (head.substr(0, 2) == "v " || head.find("\nv ") != std::string_view::npos) {
    return PointFormat::kObj;
  }
  return PointFormat::kXyz;
}

absl::Status LoadFile(const std::string& path, const ReadLimits& limits, std::string* bytes) {
  std::FILE* file = std::fopen(path.c_str(), "rb");
  if (file == nullptr) {
    const int err = errno;
    if (err == ENOENT) return absl::NotFoundError(absl::StrCat(path, ": no such file"));
    return absl::InvalidArgumentError(absl::StrCat(path, ": cannot open: ", std::strerror(err)));
  }
  struct Closer {
    std::FILE* f;
    ~Closer() { std::fclose(f); }
  } closer{file};
  if (std::fseek(file, 0, SEEK_END) != 0) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": cannot seek"));
  }
  const long size = std::ftell(file);
  if (size < 0) return absl::InvalidArgumentError(absl::StrCat(path, ": cannot tell size"));
  if (static_cast<std::uint64_t>(size) > limits.max_bytes) {
    return absl::ResourceExhaustedError(absl::StrCat(
        path, ": file has ", size, " bytes, more than the limit of ", limits.max_bytes));
  }
  std::rewind(file);
  bytes->resize(static_cast<std::size_t>(size));
  if (size > 0 && std::fread(bytes->data(), 1, bytes->size(), file) != bytes->size()) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": read failed"));
  }
  return absl::OkStatus();
}

}  // namespace

PointFormat FormatFromPath(std::string_view path) {
  const std::string ext = LowerExtension(path);
  if (ext == "ply") return PointFormat::kPly;
  if (ext == "pcd") return PointFormat::kPcd;
  if (ext == "las") return PointFormat::kLas;
  if (ext == "xyz" || ext == "txt" || ext == "csv" || ext == "pts") return PointFormat::kXyz;
  if (ext == "obj") return PointFormat::kObj;
  return PointFormat::kUnknown;
}

std::string_view FormatName(PointFormat format) {
  switch (format) {
    case PointFormat::kPly:
      return "ply";
    case PointFormat::kPcd:
      return "pcd";
    case PointFormat::kLas:
      return "las";
    case PointFormat::kXyz:
      return "xyz";
    case PointFormat::kObj:
      return "obj";
    case PointFormat::kUnknown:
      break;
  }
  return "unknown";
}

absl::StatusOr<PointSet> ReadPointBuffer(std::span<const std::uint8_t> bytes, std::string_view name,
                                         const ReadOptions& options, ReadReport* report,
                                         const Interrupter* interrupter) {
  ReadReport local_report;
  if (report == nullptr) report = &local_report;
  *report = ReadReport{};
  if (bytes.size() > options.limits.max_bytes) {
    return absl::ResourceExhaustedError(absl::StrCat(AbslView(name), ": ", bytes.size(),
                                                     " bytes, more than the limit of ",
                                                     options.limits.max_bytes));
  }
  if (WasCancelled(interrupter)) return io_internal::CancelledRead(name);
  PointFormat format = options.format;
  if (format == PointFormat::kUnknown) format = FormatFromPath(name);
  if (format == PointFormat::kUnknown) format = Sniff(bytes);
  io_internal::ReadContext ctx{bytes, name, &options, report, interrupter};
  absl::StatusOr<PointSet> result;
  switch (format) {
    case PointFormat::kPly:
      result = io_internal::ReadPly(ctx);
      break;
    case PointFormat::kPcd:
      result = io_internal::ReadPcd(ctx);
      break;
    case PointFormat::kLas:
      result = io_internal::ReadLas(ctx);
      break;
    case PointFormat::kXyz:
      result = io_internal::ReadXyz(ctx);
      break;
    case PointFormat::kObj:
      result = io_internal::ReadObj(ctx);
      break;
    case PointFormat::kUnknown:
      break;
  }
  if (result.ok()) ReportProgress(interrupter, "read", 1.0);
  return result;
}

absl::StatusOr<PointSet> ReadPointFile(const std::string& path, const ReadOptions& options,
                                       ReadReport* report, const Interrupter* interrupter) {
  std::string bytes;
  if (absl::Status s = LoadFile(path, options.limits, &bytes); !s.ok()) return s;
  return ReadPointBuffer(std::span<const std::uint8_t>(
                             reinterpret_cast<const std::uint8_t*>(bytes.data()), bytes.size()),
                         path, options, report, interrupter);
}

namespace {

absl::StatusOr<std::string> Write(const PointSet& set, PointFormat format, char separator,
                                  const WriteOptions& options, const Interrupter* interrupter) {
  if (WasCancelled(interrupter)) return absl::CancelledError("write cancelled");
  switch (format) {
    case PointFormat::kPly:
      return io_internal::WritePly(set, options.binary, interrupter);
    case PointFormat::kPcd:
      return io_internal::WritePcd(set, options.binary, interrupter);
    case PointFormat::kLas:
      return io_internal::WriteLas(set, interrupter);
    case PointFormat::kXyz:
      return io_internal::WriteXyz(set, separator, interrupter);
    case PointFormat::kObj:
      return io_internal::WriteObj(set, interrupter);
    case PointFormat::kUnknown:
      break;
  }
  return absl::InvalidArgumentError("unknown output format");
}

}  // namespace

absl::StatusOr<std::string> WritePointBuffer(const PointSet& set, PointFormat format,
                                             const WriteOptions& options,
                                             const Interrupter* interrupter) {
  if (format == PointFormat::kUnknown) format = options.format;
  return Write(set, format, ' ', options, interrupter);
}

absl::Status WritePointFile(const PointSet& set, const std::string& path,
                            const WriteOptions& options, const Interrupter* interrupter) {
  PointFormat format = options.format;
  if (format == PointFormat::kUnknown) format = FormatFromPath(path);
  if (format == PointFormat::kUnknown) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, ": unknown output format (use .ply .pcd .las .xyz .csv .obj)"));
  }
  const char separator = LowerExtension(path) == "csv" ? ',' : ' ';
  absl::StatusOr<std::string> bytes = Write(set, format, separator, options, interrupter);
  if (!bytes.ok()) return bytes.status();
  const std::string temp = path + ".part";
  std::FILE* file = std::fopen(temp.c_str(), "wb");
  if (file == nullptr) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, ": cannot create: ", std::strerror(errno)));
  }
  const bool written = std::fwrite(bytes->data(), 1, bytes->size(), file) == bytes->size();
  const bool closed = std::fclose(file) == 0;
  if (!written || !closed || std::rename(temp.c_str(), path.c_str()) != 0) {
    std::remove(temp.c_str());
    return absl::InvalidArgumentError(absl::StrCat(path, ": write failed"));
  }
  return absl::OkStatus();
}

}  // namespace scanclean
