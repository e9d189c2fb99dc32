// The two backends of the command line (client/cli/backend.h) side by side: the embedded one
// over a store in a temp dir and the remote one against a real server on 127.0.0.1, given the
// same requests, must give the same results (what the JSON lines print).
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>

#include "client/cli/backend.h"
#include "client/cli/embedded_backend.h"
#include "client/cli/remote_backend.h"
#include "server/core/io/point_file.h"
#include "server/core/sample_scan.h"
#include "server/service/scanclean_service.h"
#include "server/session/session_manager.h"
#include "tests/temp_dir.h"

namespace scanclean::cli {
namespace {

class Server {
 public:
  Server() {
    auto manager = SessionManager::Open({});
    EXPECT_TRUE(manager.ok()) << manager.status();
    manager_ = std::move(*manager);
    service::ServiceOptions options;
    options.edit_threads = 2;
    options.io_threads = 1;
    service_ = std::make_unique<service::ScanCleanService>(manager_.get(), options);
    grpc::ServerBuilder builder;
    builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port_);
    builder.RegisterService(service_.get());
    server_ = builder.BuildAndStart();
    EXPECT_NE(server_, nullptr);
  }
  ~Server() {
    service_->BeginShutdown();
    server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(5));
    service_->Stop();
  }
  std::string target() const { return "127.0.0.1:" + std::to_string(port_); }

 private:
  std::unique_ptr<SessionManager> manager_;
  std::unique_ptr<service::ScanCleanService> service_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
};

class BackendsTest : public ::testing::TestWithParam<bool> {
 protected:
  void SetUp() override {
    dir_ = testing::FreshTempDir(GetParam() ? "backends_remote" : "backends_embedded");
    if (GetParam()) {
      server_ = std::make_unique<Server>();
      absl::StatusOr<std::unique_ptr<RemoteBackend>> remote =
          OpenRemoteBackend(server_->target(), RemoteOptions{});
      ASSERT_TRUE(remote.ok()) << remote.status();
      backend_ = *std::move(remote);
    } else {
      absl::StatusOr<std::unique_ptr<Backend>> opened =
          OpenEmbeddedBackend((dir_ / "data").string());
      ASSERT_TRUE(opened.ok()) << opened.status();
      backend_ = *std::move(opened);
    }
    SampleScanOptions o;
    o.points = 3000;
    o.seed = 4;
    absl::StatusOr<PointSet> scan = MakeSampleScan(o);
    ASSERT_TRUE(scan.ok());
    scan_ = (dir_ / "scan.ply").string();
    ASSERT_TRUE(WritePointFile(*scan, scan_).ok());
  }

  std::filesystem::path dir_;
  std::unique_ptr<Server> server_;
  std::unique_ptr<Backend> backend_;
  std::string scan_;
};

TEST_P(BackendsTest, ExportReportsTheVersionAndTheLasQuantisation) {
  absl::StatusOr<ImportResult> imported = backend_->Import(scan_, "scan", nullptr);
  ASSERT_TRUE(imported.ok()) << imported.status();
  EXPECT_EQ(imported->format, "ply binary_little_endian");
  EXPECT_TRUE(imported->warnings.empty());
  absl::StatusOr<ExportResult> exported =
      backend_->Export("scan", (dir_ / "out.las").string(), false, nullptr);
  ASSERT_TRUE(exported.ok()) << exported.status();
  EXPECT_EQ(exported->version, 0u);
  EXPECT_EQ(exported->report.format_detail, "las 1.2 pdf 2");
  ASSERT_TRUE(exported->report.las.has_value());
  EXPECT_FALSE(exported->report.las->from_source);
  EXPECT_EQ(exported->report.las->merged_positions, 0u);
  // The same choice as writing the file directly.
  absl::StatusOr<PointSet> scan = ReadPointFile(scan_);
  ASSERT_TRUE(scan.ok());
  WriteReport direct;
  ASSERT_TRUE(WritePointBuffer(*scan, PointFormat::kLas, {}, nullptr, &direct).ok());
  EXPECT_EQ(exported->report.las->scale, direct.las->scale);
  EXPECT_EQ(exported->report.las->offset, direct.las->offset);
}

TEST_P(BackendsTest, SelectReportsTheVersionAndImportTheReadersWarnings) {
  std::string bytes;
  {
    std::ifstream in(scan_, std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), {});
  }
  const std::string longer = (dir_ / "longer.ply").string();
  std::ofstream(longer, std::ios::binary) << bytes << std::string(100, 'x');
  absl::StatusOr<ImportResult> imported = backend_->Import(longer, "", nullptr);
  ASSERT_TRUE(imported.ok()) << imported.status();
  EXPECT_EQ(imported->name, "longer");
  ASSERT_EQ(imported->warnings.size(), 1u);
  EXPECT_NE(imported->warnings[0].find("100 bytes after the last element"), std::string::npos)
      << imported->warnings[0];
  SelectRequest invert;
  invert.op = SelectRequest::Op::kInvert;
  absl::StatusOr<SelectResult> selected = backend_->Select("longer", invert);
  ASSERT_TRUE(selected.ok()) << selected.status();
  EXPECT_EQ(selected->version, 0u);
  EXPECT_EQ(selected->selected, imported->points);
}

TEST_P(BackendsTest, FileErrorsCarryTheSystemsReason) {
  ASSERT_TRUE(backend_->Import(scan_, "scan", nullptr).ok());
  const absl::StatusOr<ExportResult> missing =
      backend_->Export("scan", (dir_ / "nowhere" / "out.ply").string(), false, nullptr);
  EXPECT_EQ(missing.status().code(), absl::StatusCode::kNotFound) << missing.status();
  EXPECT_NE(missing.status().message().find("No such file or directory"), std::string::npos);
  const absl::StatusOr<ImportResult> taken = backend_->Import(scan_, "scan", nullptr);
  EXPECT_EQ(taken.status().code(), absl::StatusCode::kAlreadyExists);
  absl::StatusOr<InfoResult> info = backend_->Info("scan");
  ASSERT_TRUE(info.ok());
  // The message names the session that holds the name.
  EXPECT_NE(taken.status().message().find(info->id), std::string::npos) << taken.status();
}

INSTANTIATE_TEST_SUITE_P(Modes, BackendsTest, ::testing::Values(false, true),
                         [](const ::testing::TestParamInfo<bool>& mode) {
                           return mode.param ? "Remote" : "Embedded";
                         });

TEST(EmbeddedBackendTest, ReadingCommandsLeaveAMissingDataDirMissing) {
  const std::filesystem::path dir = testing::FreshTempDir("backends_lazy");
  const std::filesystem::path data = dir / "data";
  absl::StatusOr<std::unique_ptr<Backend>> backend = OpenEmbeddedBackend(data.string());
  ASSERT_TRUE(backend.ok()) << backend.status();
  absl::StatusOr<std::vector<SessionEntry>> sessions = (*backend)->ListSessions();
  ASSERT_TRUE(sessions.ok());
  EXPECT_TRUE(sessions->empty());
  EXPECT_EQ((*backend)->Info("nope").status().code(), absl::StatusCode::kNotFound);
  EXPECT_FALSE(std::filesystem::exists(data));
  SampleScanOptions o;
  o.points = 500;
  absl::StatusOr<PointSet> scan = MakeSampleScan(o);
  ASSERT_TRUE(scan.ok());
  ASSERT_TRUE(WritePointFile(*scan, (dir / "s.ply").string()).ok());
  ASSERT_TRUE((*backend)->Import((dir / "s.ply").string(), "s", nullptr).ok());
  EXPECT_TRUE(std::filesystem::is_directory(data));
  // A later process sees the session.
  absl::StatusOr<std::unique_ptr<Backend>> again = OpenEmbeddedBackend(data.string());
  ASSERT_TRUE(again.ok());
  EXPECT_TRUE((*again)->Info("s").ok());
}

}  // namespace
}  // namespace scanclean::cli
