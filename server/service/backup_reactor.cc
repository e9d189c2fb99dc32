// Backup: a consistent copy of the whole store, made on the server with SQLite's online
// backup API (SessionManager::Backup) into a directory of its own choosing, then streamed.
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <string>
#include <system_error>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/service/calls.h"
#include "server/service/status_map.h"

namespace scanclean::service {
namespace {

namespace fs = std::filesystem;

constexpr std::size_t kChunkBytes = 1u << 20;

class BackupReactor : public grpc::ServerWriteReactor<v1::BackupChunk> {
 public:
  BackupReactor(ServiceCore* core, grpc::CallbackServerContext* context) : core_(core) {
    if (absl::Status s = core_->CheckAccepting(); !s.ok()) {
      Finish(ToGrpcStatus(s));
      return;
    }
    // A copy of every session: an admin's call.
    if (absl::StatusOr<Caller> caller = core_->Authorize(*context, Role::kAdmin); !caller.ok()) {
      Finish(ToGrpcStatus(caller.status()));
      return;
    }
    core_->edit_pool().Post([this] { Prepare(); });
  }

  void OnWriteDone(bool ok) override {
    if (!ok) {
      Finish(ToGrpcStatus(absl::CancelledError("the client stopped reading")));
      return;
    }
    Next();
  }
  void OnCancel() override { cancelled_ = true; }
  void OnDone() override {
    std::error_code ec;
    if (!dir_.empty()) fs::remove_all(dir_, ec);
    delete this;
  }

 private:
  void Prepare() {
    static std::atomic<std::uint64_t> counter{0};
    const std::string& data_dir = core_->manager()->data_dir();
    if (data_dir.empty()) {
      Finish(ToGrpcStatus(absl::FailedPreconditionError(
          "the server keeps its sessions in memory (no --data-dir): there is no store to copy")));
      return;
    }
    dir_ = (fs::path(data_dir) / "tmp" /
            absl::StrCat("backup-", ::getpid(), "-", counter.fetch_add(1)))
               .string();
    if (absl::Status s = core_->manager()->Backup(dir_, &skipped_); !s.ok()) {
      Finish(ToGrpcStatus(s));
      return;
    }
    files_.push_back("catalog.db");
    std::error_code ec;
    for (const auto& file : fs::directory_iterator(fs::path(dir_) / "sessions", ec)) {
      files_.push_back("sessions/" + file.path().filename().string());
    }
    spdlog::info("backup: {} files, {} damaged sessions skipped", files_.size(), skipped_.size());
    Next();
  }

  // Writes the next chunk: skipped sessions first, then each file in order.
  void Next() {
    if (cancelled_) {
      Finish(ToGrpcStatus(absl::CancelledError("backup cancelled")));
      return;
    }
    chunk_.Clear();
    if (next_skipped_ < skipped_.size()) {
      const DamagedSession& d = skipped_[next_skipped_++];
      chunk_.set_path(absl::StrCat("sessions/", d.id, ".db"));
      chunk_.set_skipped(d.reason);
      StartWrite(&chunk_);
      return;
    }
    while (next_file_ < files_.size() && !in_.is_open()) {
      const fs::path path = fs::path(dir_) / files_[next_file_];
      std::error_code ec;
      file_bytes_ = fs::file_size(path, ec);
      offset_ = 0;
      in_.open(path, std::ios::binary);
      if (!in_) {
        Finish(
            ToGrpcStatus(absl::InternalError(absl::StrCat("backup: cannot read ", path.string()))));
        return;
      }
    }
    if (!in_.is_open()) {
      Finish(grpc::Status::OK);
      return;
    }
    std::string data(std::min<std::uint64_t>(kChunkBytes, file_bytes_ - offset_), '\0');
    in_.read(data.data(), static_cast<std::streamsize>(data.size()));
    chunk_.set_path(files_[next_file_]);
    chunk_.set_offset(offset_);
    chunk_.set_file_bytes(file_bytes_);
    offset_ += data.size();
    chunk_.set_data(std::move(data));
    if (offset_ >= file_bytes_) {
      chunk_.set_last(true);
      in_.close();
      ++next_file_;
    }
    StartWrite(&chunk_);
  }

  ServiceCore* core_;
  std::atomic<bool> cancelled_{false};
  std::string dir_;
  std::vector<DamagedSession> skipped_;
  std::size_t next_skipped_ = 0;
  std::vector<std::string> files_;
  std::size_t next_file_ = 0;
  std::ifstream in_;
  std::uint64_t file_bytes_ = 0;
  std::uint64_t offset_ = 0;
  v1::BackupChunk chunk_;
};

}  // namespace

grpc::ServerWriteReactor<v1::BackupChunk>* NewBackupReactor(ServiceCore* core,
                                                            grpc::CallbackServerContext* context) {
  return new BackupReactor(core, context);
}

}  // namespace scanclean::service
