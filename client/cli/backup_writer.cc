#include "client/cli/backup_writer.h"

#include <filesystem>
#include <system_error>

#include "absl/strings/str_cat.h"
#include "server/session/session_manager.h"

namespace scanclean::cli {
namespace {

namespace fs = std::filesystem;

// "sessions/<id>.db": the only files besides the catalog a data directory's copy holds.
bool IsSessionFile(const std::string& path) {
  constexpr std::string_view kPrefix = "sessions/";
  constexpr std::string_view kSuffix = ".db";
  if (!path.starts_with(kPrefix) || !path.ends_with(kSuffix)) return false;
  return LooksLikeSessionId(
      std::string_view(path).substr(kPrefix.size(), path.size() - kPrefix.size() - kSuffix.size()));
}

}  // namespace

absl::Status BackupWriter::Begin() {
  std::error_code ec;
  if (fs::exists(dir_, ec) && !fs::is_empty(dir_, ec)) {
    return absl::FailedPreconditionError(absl::StrCat("backup: '", dir_, "' is not empty"));
  }
  fs::create_directories(fs::path(dir_) / "sessions", ec);
  if (ec) return absl::UnavailableError(absl::StrCat("backup: '", dir_, "': ", ec.message()));
  result_.dir = dir_;
  return absl::OkStatus();
}

absl::Status BackupWriter::Add(const v1::BackupChunk& chunk) {
  const std::string& path = chunk.path();
  if (path != "catalog.db" && !IsSessionFile(path)) {
    return absl::DataLossError(
        absl::StrCat("backup: the server sent a file named '", path.substr(0, 80), "'"));
  }
  if (!chunk.skipped().empty()) {
    result_.skipped.push_back(absl::StrCat(path.substr(9, 14), ": ", chunk.skipped()));
    return absl::OkStatus();
  }
  if (path_.empty()) {
    if (chunk.offset() != 0) return absl::DataLossError("backup: a file began past its start");
    path_ = path;
    offset_ = 0;
    out_.open(fs::path(dir_) / path, std::ios::binary | std::ios::trunc);
    if (!out_) return absl::UnavailableError(absl::StrCat("backup: cannot write ", path));
  } else if (path != path_ || chunk.offset() != offset_) {
    return absl::DataLossError(absl::StrCat("backup: ", path_, " was cut short"));
  }
  out_.write(chunk.data().data(), static_cast<std::streamsize>(chunk.data().size()));
  offset_ += chunk.data().size();
  if (!out_) return absl::UnavailableError(absl::StrCat("backup: cannot write ", path));
  if (chunk.last()) {
    out_.close();
    if (offset_ != chunk.file_bytes()) {
      return absl::DataLossError(absl::StrCat("backup: ", path_, " holds ", offset_, " of ",
                                              chunk.file_bytes(), " bytes"));
    }
    catalog_ = catalog_ || path_ == "catalog.db";
    ++result_.files;
    result_.bytes += offset_;
    path_.clear();
  }
  return absl::OkStatus();
}

absl::Status BackupWriter::End() {
  if (!path_.empty()) {
    return absl::FailedPreconditionError(absl::StrCat("backup: ", path_, " is incomplete"));
  }
  if (!catalog_) return absl::FailedPreconditionError("backup: the catalog did not arrive");
  return absl::OkStatus();
}

}  // namespace scanclean::cli
