#include "server/core/io/point_file.h"

#include <algorithm>
#include <cstring>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "server/core/io/file_bytes.h"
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

// The format whose signature the first bytes carry (`ply`, `LASF`, a PCD header), else
// kUnknown: text and OBJ have no signature, so they need their extension.
PointFormat Sniff(std::span<const std::uint8_t> bytes) {
  if (StartsWith(bytes, "ply\n") || StartsWith(bytes, "ply\r\n")) return PointFormat::kPly;
  if (StartsWith(bytes, "LASF")) return PointFormat::kLas;
  const std::string_view head(reinterpret_cast<const char*>(bytes.data()),
                              std::min<std::size_t>(bytes.size(), 4096));
  if (head.find("# .PCD") == 0 || head.substr(0, 8) == "VERSION " ||
      ((head.substr(0, 7) == "FIELDS " || head.find("\nFIELDS ") != std::string_view::npos) &&
       head.find("\nDATA ") != std::string_view::npos)) {
    return PointFormat::kPcd;
  }
  return PointFormat::kUnknown;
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

std::string_view KnownExtensions() { return ".ply .pcd .las .xyz .txt .csv .pts .obj"; }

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
  if (bytes.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat(AbslView(name), ": the file is empty (0 bytes)"));
  }
  PointFormat format = options.format;
  if (format == PointFormat::kUnknown) format = FormatFromPath(name);
  if (format == PointFormat::kUnknown) format = Sniff(bytes);
  if (format == PointFormat::kUnknown) {
    const std::string ext = LowerExtension(name);
    return absl::InvalidArgumentError(absl::StrCat(
        AbslView(name), ": ",
        ext.empty() ? "no file extension" : "unknown extension '." + ext + "'",
        " and no PLY, PCD or LAS signature; known extensions: ", AbslView(KnownExtensions())));
  }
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
  if (result.ok()) {
    ReportProgress(interrupter, "read", 1.0);
    if (result->empty() && report->points_in_file == 0) {
      report->warnings.push_back(absl::StrCat(AbslView(name), ": the file holds no points"));
    }
  }
  return result;
}

absl::StatusOr<PointSet> ReadPointFile(const std::string& path, const ReadOptions& options,
                                       ReadReport* report, const Interrupter* interrupter) {
  std::string bytes;
  if (absl::Status s = ReadFileBytes(path, options.limits.max_bytes, &bytes); !s.ok()) return s;
  return ReadPointBuffer(std::span<const std::uint8_t>(
                             reinterpret_cast<const std::uint8_t*>(bytes.data()), bytes.size()),
                         path, options, report, interrupter);
}

namespace {

// "las 1.2 pdf 3" from a LAS header.
std::string LasDetail(const std::string& bytes) {
  if (bytes.size() < 105) return "las";
  const auto byte = [&](std::size_t i) {
    return static_cast<unsigned>(static_cast<unsigned char>(bytes[i]));
  };
  return absl::StrCat("las ", byte(24), ".", byte(25), " pdf ", byte(104) & 0x3fu);
}

absl::StatusOr<std::string> Write(const PointSet& set, PointFormat format, char separator,
                                  const WriteOptions& options, const Interrupter* interrupter,
                                  WriteReport* report) {
  if (WasCancelled(interrupter)) return absl::CancelledError("write cancelled");
  WriteReport local;
  if (report == nullptr) report = &local;
  *report = WriteReport{};
  report->points = set.size();
  const char* encoding = options.binary ? "binary" : "ascii";
  switch (format) {
    case PointFormat::kPly:
      report->format_detail = options.binary ? "ply binary_little_endian" : "ply ascii";
      return io_internal::WritePly(set, options.binary, interrupter);
    case PointFormat::kPcd:
      report->format_detail = absl::StrCat("pcd ", encoding);
      return io_internal::WritePcd(set, options.binary, interrupter);
    case PointFormat::kLas: {
      LasQuantization quantization;
      absl::StatusOr<std::string> bytes = io_internal::WriteLas(set, interrupter, &quantization);
      if (bytes.ok()) {
        report->format_detail = LasDetail(*bytes);
        report->las = quantization;
      }
      return bytes;
    }
    case PointFormat::kXyz:
      report->format_detail = "xyz text";
      return io_internal::WriteXyz(set, separator, interrupter);
    case PointFormat::kObj:
      report->format_detail = "obj vertices";
      return io_internal::WriteObj(set, interrupter);
    case PointFormat::kUnknown:
      break;
  }
  return absl::InvalidArgumentError("unknown output format");
}

absl::Status UnknownOutputFormat(const std::string& path) {
  return absl::InvalidArgumentError(
      absl::StrCat(path, ": unknown output format (use ", AbslView(KnownExtensions()), ")"));
}

}  // namespace

absl::StatusOr<std::string> WritePointBuffer(const PointSet& set, PointFormat format,
                                             const WriteOptions& options,
                                             const Interrupter* interrupter, WriteReport* report) {
  if (format == PointFormat::kUnknown) format = options.format;
  return Write(set, format, ' ', options, interrupter, report);
}

absl::Status CheckOutputPath(const std::string& path) {
  if (FormatFromPath(path) == PointFormat::kUnknown) return UnknownOutputFormat(path);
  return CheckWritable(path);
}

absl::Status WritePointFile(const PointSet& set, const std::string& path,
                            const WriteOptions& options, const Interrupter* interrupter,
                            WriteReport* report) {
  PointFormat format = options.format;
  if (format == PointFormat::kUnknown) format = FormatFromPath(path);
  if (format == PointFormat::kUnknown) return UnknownOutputFormat(path);
  if (absl::Status s = CheckWritable(path); !s.ok()) return s;
  const char separator = LowerExtension(path) == "csv" ? ',' : ' ';
  absl::StatusOr<std::string> bytes = Write(set, format, separator, options, interrupter, report);
  if (!bytes.ok()) return bytes.status();
  return WriteFileBytes(path, *bytes);
}

}  // namespace scanclean
