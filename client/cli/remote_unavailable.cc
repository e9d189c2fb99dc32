// Remote mode in builds without the gRPC layer (fuzzing builds): every remote command fails
// with UNIMPLEMENTED instead of the build needing the client library.
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "client/cli/remote_backend.h"
#include "client/cli/watch_command.h"

namespace scanclean::cli {
namespace {

absl::Status NoRemote() {
  return absl::UnimplementedError("this scanclean was built without the gRPC client (no --server)");
}

class UnavailableBackend : public RemoteBackend {
 public:
  explicit UnavailableBackend(std::string target) : target_(std::move(target)) {}
  const std::string& target() const override { return target_; }
  absl::StatusOr<ImportResult> Import(const std::string&, const std::string&,
                                      const Interrupter*) override {
    return NoRemote();
  }
  absl::StatusOr<ExportResult> Export(const std::string&, const std::string&, bool,
                                      const Interrupter*) override {
    return NoRemote();
  }
  absl::StatusOr<std::vector<SessionEntry>> ListSessions() override { return NoRemote(); }
  absl::Status DeleteSession(const std::string&) override { return NoRemote(); }
  absl::StatusOr<BackupResult> Backup(const std::string&) override { return NoRemote(); }
  absl::StatusOr<InfoResult> Info(const std::string&) override { return NoRemote(); }
  absl::StatusOr<EditResult> ApplyTool(const std::string&, const ToolRequest&,
                                       const Interrupter*) override {
    return NoRemote();
  }
  absl::StatusOr<SelectResult> Select(const std::string&, const SelectRequest&) override {
    return NoRemote();
  }
  absl::StatusOr<EditResult> Undo(const std::string&) override { return NoRemote(); }
  absl::StatusOr<EditResult> Redo(const std::string&) override { return NoRemote(); }
  absl::StatusOr<FetchResult> Fetch(const std::string&) override { return NoRemote(); }
  absl::StatusOr<ClassifyResult> Classify(const std::string&, const ToolRequest&, bool,
                                          const Interrupter*) override {
    return NoRemote();
  }
  absl::StatusOr<std::vector<ToolInfo>> Tools() override { return NoRemote(); }

 private:
  std::string target_;
};

}  // namespace

absl::StatusOr<std::unique_ptr<RemoteBackend>> OpenRemoteBackend(const std::string& target,
                                                                 const RemoteOptions&) {
  return std::make_unique<UnavailableBackend>(target);
}

void WaitForStartingServer(grpc::Channel&) {}

absl::Status RunWatch(const std::string&, const RemoteOptions&, const WatchArgs&, const Printer&) {
  return NoRemote();
}

}  // namespace scanclean::cli
