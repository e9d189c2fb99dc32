// A real server on 127.0.0.1:0 in the test process, for the service tests.
#ifndef SCANCLEAN_TESTS_SERVICE_TEST_SERVER_H_
#define SCANCLEAN_TESTS_SERVICE_TEST_SERVER_H_

#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <chrono>
#include <memory>
#include <string>
#include <utility>

#include "client/lib/session_handle.h"
#include "server/service/scanclean_service.h"
#include "server/session/session_manager.h"

namespace scanclean::testing {

inline constexpr std::chrono::milliseconds kWait = std::chrono::seconds(60);

class TestServer {
 public:
  explicit TestServer(const service::ServiceOptions& options = MakeOptions(),
                      SessionManager::Options manager_options = {}) {
    auto manager = SessionManager::Open(manager_options);
    EXPECT_TRUE(manager.ok()) << manager.status();
    manager_ = std::move(*manager);
    service_ = std::make_unique<service::ScanCleanService>(manager_.get(), options);
    grpc::ServerBuilder builder;
    builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port_);
    builder.SetMaxReceiveMessageSize(16 << 20);
    builder.RegisterService(service_.get());
    server_ = builder.BuildAndStart();
    EXPECT_NE(server_, nullptr);
    EXPECT_NE(port_, 0);
    channel_ = client::Connect("127.0.0.1:" + std::to_string(port_));
  }

  ~TestServer() { Shutdown(); }

  void Shutdown() {
    if (server_ == nullptr) return;
    service_->BeginShutdown();
    server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(5));
    service_->Stop();
    server_.reset();
  }

  static service::ServiceOptions MakeOptions() {
    service::ServiceOptions o;
    o.edit_threads = 2;
    o.io_threads = 1;
    return o;
  }

  const std::shared_ptr<grpc::Channel>& channel() const { return channel_; }
  // A channel on a connection of its own (channels with equal arguments share one).
  std::shared_ptr<grpc::Channel> NewConnection() const {
    grpc::ChannelArguments args;
    args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
    args.SetMaxReceiveMessageSize(64 << 20);
    return grpc::CreateCustomChannel("127.0.0.1:" + std::to_string(port_),
                                     grpc::InsecureChannelCredentials(), args);
  }
  std::unique_ptr<v1::ScanClean::Stub> stub() const { return v1::ScanClean::NewStub(channel_); }
  SessionManager& manager() { return *manager_; }
  service::ScanCleanService& service() { return *service_; }

  // The session's points and version, straight from the session layer.
  std::pair<PointSet, std::uint64_t> State(const std::string& id) {
    auto session = manager_->Get(id);
    EXPECT_TRUE(session.ok()) << session.status();
    return (*session)->Snapshot();
  }

 private:
  std::unique_ptr<SessionManager> manager_;
  std::unique_ptr<service::ScanCleanService> service_;
  std::unique_ptr<grpc::Server> server_;
  std::shared_ptr<grpc::Channel> channel_;
  int port_ = 0;
};

// A generated sphere with 0.2 % noise and 1 % outliers.
inline v1::SampleScan Sample(std::uint64_t points, std::uint64_t seed) {
  v1::SampleScan s;
  s.set_shape(v1::SampleScan::SHAPE_SPHERE);
  s.set_points(points);
  s.set_noise(0.002);
  s.set_uniform_outliers(0.01);
  s.set_seed(seed);
  return s;
}

}  // namespace scanclean::testing

#endif  // SCANCLEAN_TESTS_SERVICE_TEST_SERVER_H_
