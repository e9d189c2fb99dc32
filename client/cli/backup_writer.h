// Writing a Backup stream (scanclean.v1.BackupChunk) into a directory.
#ifndef SCANCLEAN_CLIENT_CLI_BACKUP_WRITER_H_
#define SCANCLEAN_CLIENT_CLI_BACKUP_WRITER_H_

#include <cstdint>
#include <fstream>
#include <string>

#include "absl/status/status.h"
#include "client/cli/backend.h"
#include "scanclean/v1/scanclean.pb.h"

namespace scanclean::cli {

// Writes the files of a backup below `dir`. Every path is checked before anything is written
// (only "catalog.db" and "sessions/<session id>.db": a server cannot make the client write
// elsewhere), every file must arrive in order and complete.
class BackupWriter {
 public:
  explicit BackupWriter(std::string dir) : dir_(std::move(dir)) {}
  // Creates `dir` (absent or empty) and its sessions directory.
  absl::Status Begin();
  absl::Status Add(const v1::BackupChunk& chunk);
  // FailedPrecondition when a file was left incomplete or the catalog is missing.
  absl::Status End();
  const BackupResult& result() const { return result_; }

 private:
  std::string dir_;
  std::string path_;  // the file being written ("" between files)
  std::uint64_t offset_ = 0;
  std::ofstream out_;
  bool catalog_ = false;
  BackupResult result_;
};

}  // namespace scanclean::cli

#endif  // SCANCLEAN_CLIENT_CLI_BACKUP_WRITER_H_
