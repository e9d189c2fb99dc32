// scanclean-server: the gRPC editing service (scanclean.v1.ScanClean) over a session store.
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <pthread.h>
#include <signal.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>

#include "server/core/memory.h"
#include "server/service/scanclean_service.h"
#include "server/session/session_manager.h"

namespace {

// Host part of "host:port", "[v6]:port" or "unix:..." (returned whole).
std::string HostOf(const std::string& address) {
  if (address.rfind("unix:", 0) == 0) return address;
  if (!address.empty() && address.front() == '[') {
    const std::size_t close = address.find(']');
    return close == std::string::npos ? address : address.substr(1, close - 1);
  }
  const std::size_t colon = address.rfind(':');
  return colon == std::string::npos ? address : address.substr(0, colon);
}

bool IsLoopback(const std::string& address) {
  const std::string host = HostOf(address);
  if (host.rfind("unix:", 0) == 0) return true;  // local socket
  return host == "localhost" || host == "::1" || host.rfind("127.", 0) == 0;
}

bool WritePortFile(const std::string& path, int port) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp);
    out << port << "\n";
    if (!out) return false;
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  return !ec;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"scanclean-server: the scanclean editing service (gRPC, scanclean.v1)"};
  std::string listen = "127.0.0.1:0";
  std::string port_file;
  std::string data_dir;
  bool insecure = false;
  std::string log_level = "info";
  std::uint64_t max_upload_mib = 4096;
  int threads = 0;
  double shutdown_grace = 5.0;
  std::size_t keep_free_mib = scanclean::kDefaultKeptFreeBytes >> 20;
  app.add_option("--listen", listen, "HOST:PORT to listen on (port 0 picks a free port)")
      ->capture_default_str();
  app.add_option("--port-file", port_file, "write the bound port to this file once listening");
  app.add_option("--data-dir", data_dir,
                 "session store directory (SQLite); empty keeps sessions in memory only");
  app.add_flag("--insecure", insecure,
               "allow listening on a non-loopback address without TLS or authentication");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off")
      ->capture_default_str();
  app.add_option("--max-upload-mib", max_upload_mib, "largest accepted upload, MiB")
      ->capture_default_str();
  app.add_option("--threads", threads, "tool worker threads (0 = one per core)")
      ->capture_default_str();
  app.add_option("--keep-free-mib", keep_free_mib,
                 "freed memory kept for the next tool call instead of returned to the system, "
                 "MiB (0 = the C library's default)")
      ->capture_default_str();
  app.add_option("--shutdown-grace", shutdown_grace,
                 "seconds in-flight calls get to finish on SIGINT/SIGTERM")
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);

  spdlog::level::level_enum level = spdlog::level::from_str(log_level);
  if (level == spdlog::level::off && log_level != "off") {
    std::fprintf(stderr, "scanclean-server: unknown --log-level '%s'\n", log_level.c_str());
    return 2;
  }
  spdlog::set_level(level);
  // Before any worker thread allocates.
  scanclean::KeepFreedMemory(keep_free_mib << 20);

  if (!IsLoopback(listen) && !insecure) {
    std::fprintf(stderr,
                 "scanclean-server: refusing to listen on non-loopback address '%s' without "
                 "TLS and authentication; pass --insecure to do it anyway\n",
                 listen.c_str());
    return 2;
  }

  // Signals are taken by sigwait below; block them before any thread starts.
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);

  scanclean::SessionManager::Options manager_options;
  manager_options.data_dir = data_dir;
  absl::StatusOr<std::unique_ptr<scanclean::SessionManager>> manager =
      scanclean::SessionManager::Open(manager_options);
  if (!manager.ok()) {
    spdlog::error("cannot open the session store: {}", std::string(manager.status().message()));
    return 1;
  }

  scanclean::service::ServiceOptions options;
  options.max_upload_bytes = max_upload_mib << 20;
  options.edit_threads = threads;
  scanclean::service::ScanCleanService service(manager->get(), options);

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort(listen, grpc::InsecureServerCredentials(), &port);
  builder.SetMaxReceiveMessageSize(16 << 20);
  builder.SetMaxSendMessageSize(64 << 20);
  builder.RegisterService(&service);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  if (server == nullptr || port == 0) {
    spdlog::error("cannot listen on {}", listen);
    return 1;
  }
  spdlog::info("scanclean-server listening on {} (port {}), data dir '{}'", listen, port,
               data_dir.empty() ? "(memory)" : data_dir);
  if (!port_file.empty() && !WritePortFile(port_file, port)) {
    spdlog::error("cannot write the port file {}", port_file);
    server->Shutdown();
    return 1;
  }

  int signal_number = 0;
  sigwait(&signals, &signal_number);
  spdlog::info("signal {}: shutting down", signal_number);
  service.BeginShutdown();
  if (auto* health = server->GetHealthCheckService()) health->Shutdown();
  server->Shutdown(std::chrono::system_clock::now() +
                   std::chrono::milliseconds(static_cast<long>(shutdown_grace * 1000)));
  service.Stop();
  spdlog::info("stopped");
  return 0;
}
