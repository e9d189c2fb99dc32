// scanclean-server: the gRPC editing service (scanclean.v1.ScanClean) over a session store.
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <pthread.h>
#include <signal.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <memory>
#include <optional>
#include <string>

#include "absl/strings/str_cat.h"
#include "server/core/memory.h"
#include "server/core/memory_budget.h"
#include "server/core/net_address.h"
#include "server/metrics_http.h"
#include "server/service/auth.h"
#include "server/service/scanclean_service.h"
#include "server/service/tls.h"
#include "server/session/session_manager.h"

namespace {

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

// The tokens file, with a warning when every user of the machine may read it.
absl::StatusOr<std::shared_ptr<const scanclean::service::TokenTable>> LoadTokens(
    const std::string& path) {
  absl::StatusOr<scanclean::service::TokenTable> table = scanclean::service::TokenTable::Load(path);
  if (!table.ok()) return table.status();
  std::error_code ec;
  const auto perms = std::filesystem::status(path, ec).permissions();
  using std::filesystem::perms;
  if (!ec && (perms & perms::others_read) != perms::none) {
    spdlog::warn("tokens file {} is readable by every user of this machine (chmod o-r it)", path);
  }
  return std::make_shared<const scanclean::service::TokenTable>(*std::move(table));
}

}  // namespace

int main(int argc, char** argv) {
  // Signals are taken by sigwait below. They are blocked first of all, before anything can
  // start a thread (gRPC's credentials start executor threads): a thread with them unblocked
  // would take a SIGTERM sent during startup into the handler below and lose it, and the
  // server would never stop. Blocked everywhere, a signal waits until sigwait. The handler
  // does nothing: as process 1 of a container the kernel drops every signal whose disposition
  // is the default, blocked or not, and SIGTERM / SIGHUP would never arrive.
  sigset_t signals;
  sigemptyset(&signals);
  for (const int signal_number : {SIGINT, SIGTERM, SIGHUP}) sigaddset(&signals, signal_number);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);
  struct sigaction ignore {};
  ignore.sa_handler = [](int) {};
  for (const int signal_number : {SIGINT, SIGTERM, SIGHUP}) {
    sigaction(signal_number, &ignore, nullptr);
  }

  CLI::App app{"scanclean-server: the scanclean editing service (gRPC, scanclean.v1)"};
  std::string listen = "127.0.0.1:0";
  std::string port_file;
  std::string data_dir;
  bool insecure = false;
  scanclean::service::ServerTlsFiles tls;
  std::string tokens_file;
  std::string log_level = "info";
  std::uint64_t max_upload_mib = 4096;
  int threads = 0;
  double shutdown_grace = 5.0;
  double drain_seconds = 0.0;
  double max_tool_seconds = 0.0;
  std::size_t keep_free_mib = scanclean::kDefaultKeptFreeBytes >> 20;
  std::uint64_t max_memory_mib = 0;
  std::string metrics_listen;
  std::size_t max_watchers_per_session =
      scanclean::service::ServiceOptions{}.max_watchers_per_session;
  app.add_option("--listen", listen, "HOST:PORT to listen on (port 0 picks a free port)")
      ->capture_default_str();
  app.add_option("--port-file", port_file, "write the bound port to this file once listening");
  app.add_option("--data-dir", data_dir,
                 "session store directory (SQLite); empty keeps sessions in memory only");
  app.add_option("--tls-cert", tls.cert_file, "PEM certificate chain: serve TLS (with --tls-key)");
  app.add_option("--tls-key", tls.key_file, "PEM private key of --tls-cert");
  app.add_option("--tls-client-ca", tls.client_ca_file,
                 "PEM roots of client certificates: require mutual TLS");
  app.add_option("--tokens", tokens_file,
                 "tokens file (TOKEN ROLE IDENTITY [SESSION-PATTERN] per line): authenticate "
                 "every call; re-read on SIGHUP");
  app.add_flag("--insecure", insecure,
               "allow listening on a non-loopback address without TLS and tokens (and serving "
               "--metrics-listen there)");
  app.add_option("--metrics-listen", metrics_listen,
                 "HOST:PORT to serve Prometheus metrics on (GET /metrics, plain HTTP, no "
                 "authentication: a loopback address unless --insecure; port 0 picks one)");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off")
      ->capture_default_str();
  app.add_option("--max-upload-mib", max_upload_mib, "largest accepted upload, MiB")
      ->capture_default_str();
  app.add_option("--max-memory-mib", max_memory_mib,
                 "memory budget of the process, MiB: uploads, sample scans, tools, downloads, "
                 "watch snapshots and the sessions reserve from it and are refused with "
                 "RESOURCE_EXHAUSTED when it is spent (0 = from the machine: the cgroup limit, "
                 "else the physical memory, less 10 % and at least 256 MiB)")
      ->capture_default_str();
  app.add_option("--max-watchers-per-session", max_watchers_per_session,
                 "open Watch streams one session may have; more are refused with "
                 "RESOURCE_EXHAUSTED (0 = no limit)")
      ->capture_default_str();
  app.add_option("--threads", threads, "tool worker threads (0 = one per core)")
      ->capture_default_str();
  app.add_option("--keep-free-mib", keep_free_mib,
                 "freed memory kept for the next tool call instead of returned to the system, "
                 "MiB (0 = the C library's default)")
      ->capture_default_str();
  app.add_option("--max-tool-seconds", max_tool_seconds,
                 "longest one tool run may take, seconds; a run stopped by it changes nothing "
                 "(0 = no limit)")
      ->capture_default_str();
  app.add_option("--shutdown-grace", shutdown_grace,
                 "seconds in-flight calls get to finish on SIGINT/SIGTERM")
      ->capture_default_str();
  app.add_option("--drain-seconds", drain_seconds,
                 "on SIGINT/SIGTERM, seconds of health NOT_SERVING while calls are still served, "
                 "for a load balancer to stop sending new ones (a second signal ends it)")
      ->check(CLI::Range(0.0, 3600.0))
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);

  spdlog::level::level_enum level = spdlog::level::from_str(log_level);
  if (level == spdlog::level::off && log_level != "off") {
    std::fprintf(stderr, "scanclean-server: unknown --log-level '%s'\n", log_level.c_str());
    return 2;
  }
  spdlog::set_level(level);

  const scanclean::MachineMemory machine = scanclean::DetectMachineMemory();
  const std::size_t budget_bytes = max_memory_mib != 0
                                       ? scanclean::SaturatingBytes(max_memory_mib, 1u << 20)
                                       : scanclean::DefaultMemoryBudgetBytes(machine);
  scanclean::MemoryBudget memory_budget(budget_bytes, "--max-memory-mib");
  spdlog::info("memory budget {} ({}; the machine: {} of {})", scanclean::FormatMiB(budget_bytes),
               max_memory_mib != 0 ? "--max-memory-mib" : "from the machine",
               scanclean::FormatMiB(machine.bytes), machine.source);
  // Before any worker thread allocates.
  scanclean::KeepFreedMemory(keep_free_mib << 20);

  absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> credentials =
      scanclean::service::MakeServerCredentials(tls);
  if (!credentials.ok()) {
    std::fprintf(stderr, "scanclean-server: %s\n",
                 std::string(credentials.status().message()).c_str());
    return 2;
  }
  std::shared_ptr<const scanclean::service::TokenTable> tokens;
  if (!tokens_file.empty()) {
    absl::StatusOr<std::shared_ptr<const scanclean::service::TokenTable>> loaded =
        LoadTokens(tokens_file);
    if (!loaded.ok()) {
      std::fprintf(stderr, "scanclean-server: %s\n",
                   std::string(loaded.status().message()).c_str());
      return 2;
    }
    tokens = *std::move(loaded);
  }
  const bool secured = !tls.cert_file.empty() && tokens != nullptr;
  std::optional<scanclean::HostPort> metrics_address;
  if (!metrics_listen.empty()) {
    absl::StatusOr<scanclean::HostPort> parsed = scanclean::SplitHostPort(metrics_listen);
    if (!parsed.ok()) {
      std::fprintf(stderr, "scanclean-server: --metrics-listen: %s\n",
                   std::string(parsed.status().message()).c_str());
      return 2;
    }
    if (!scanclean::IsLoopbackAddress(metrics_listen) && !insecure) {
      std::fprintf(stderr,
                   "scanclean-server: refusing to serve metrics on '%s', which is not a loopback "
                   "address: the endpoint has no TLS and no authentication; pass --insecure to "
                   "do it anyway\n",
                   metrics_listen.c_str());
      return 2;
    }
    metrics_address = *std::move(parsed);
  }
  if (!scanclean::IsLoopbackAddress(listen) && !secured) {
    if (!insecure) {
      std::fprintf(stderr,
                   "scanclean-server: refusing to listen on '%s', which is not a loopback "
                   "address, without TLS (--tls-cert, --tls-key) and tokens (--tokens); pass "
                   "--insecure to do it anyway\n",
                   listen.c_str());
      return 2;
    }
    spdlog::warn(
        "listening on {} without {}: anyone who reaches the port can read and change "
        "every session",
        listen, tls.cert_file.empty() ? "TLS" : "tokens");
  }
  auto authenticator = std::make_shared<scanclean::service::Authenticator>(tokens);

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
  options.authenticator = authenticator;
  options.max_tool_seconds = max_tool_seconds;
  options.memory_budget = &memory_budget;
  options.max_watchers_per_session = max_watchers_per_session;
  scanclean::service::ScanCleanService service(manager->get(), options);

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort(listen, *credentials, &port);
  builder.SetMaxReceiveMessageSize(16 << 20);
  builder.SetMaxSendMessageSize(64 << 20);
  builder.RegisterService(&service);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  if (server == nullptr || port == 0) {
    spdlog::error("cannot listen on {}", listen);
    return 1;
  }
  // "scanclean.store": SERVING while every session is served, NOT_SERVING while one is
  // damaged (ListSessions names it); the empty service name stays SERVING.
  if (grpc::HealthCheckServiceInterface* health = server->GetHealthCheckService()) {
    scanclean::SessionManager* sessions = manager->get();
    auto report = [health, sessions] {
      health->SetServingStatus("scanclean.store", sessions->Health().damaged.empty());
    };
    report();
    sessions->SetDamageListener(report);
  }
  spdlog::info("scanclean-server listening on {} (port {}, {}{}, {}), data dir '{}'", listen, port,
               tls.cert_file.empty() ? "plaintext" : "TLS",
               tls.client_ca_file.empty() ? "" : " with client certificates",
               tokens == nullptr ? std::string("no authentication")
                                 : absl::StrCat(tokens->tokens(), " tokens, ",
                                                tokens->certificate_rules(), " certificate rules"),
               data_dir.empty() ? "(memory)" : data_dir);
  scanclean::MetricsHttpServer metrics;
  if (metrics_address.has_value()) {
    if (absl::Status s =
            metrics.Start(*metrics_address, [&service] { return service.MetricsText(); });
        !s.ok()) {
      spdlog::error("{}", std::string(s.message()));
      server->Shutdown();
      return 1;
    }
    spdlog::info("metrics on http://{}:{}/metrics",
                 metrics_address->host.empty() ? "0.0.0.0" : metrics_address->host, metrics.port());
  }
  if (!port_file.empty() && !WritePortFile(port_file, port)) {
    spdlog::error("cannot write the port file {}", port_file);
    server->Shutdown();
    return 1;
  }

  int signal_number = 0;
  for (;;) {
    sigwait(&signals, &signal_number);
    if (signal_number != SIGHUP) break;
    if (tokens_file.empty()) {
      spdlog::info("SIGHUP: no tokens file to read again");
      continue;
    }
    absl::StatusOr<std::shared_ptr<const scanclean::service::TokenTable>> reloaded =
        LoadTokens(tokens_file);
    if (!reloaded.ok()) {
      spdlog::error("SIGHUP: keeping the previous tokens: {}",
                    std::string(reloaded.status().message()));
      continue;
    }
    spdlog::info("SIGHUP: tokens read again from {}: {} tokens, {} certificate rules", tokens_file,
                 (*reloaded)->tokens(), (*reloaded)->certificate_rules());
    authenticator->Replace(*std::move(reloaded));
  }
  auto* health = server->GetHealthCheckService();
  if (drain_seconds > 0.0) {
    // Draining: health says NOT_SERVING and every call is still served, until the time is up
    // or a second SIGINT/SIGTERM comes (a SIGHUP now is ignored).
    spdlog::info("signal {}: draining for {} s (health NOT_SERVING)", signal_number, drain_seconds);
    if (health != nullptr) health->SetServingStatus(false);
    const auto until = std::chrono::steady_clock::now() +
                       std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                           std::chrono::duration<double>(drain_seconds));
    for (;;) {
      const auto left = until - std::chrono::steady_clock::now();
      if (left <= std::chrono::steady_clock::duration::zero()) break;
      const auto ns = std::chrono::duration_cast<std::chrono::nanoseconds>(left).count();
      timespec timeout{static_cast<time_t>(ns / 1000000000), static_cast<long>(ns % 1000000000)};
      const int got = sigtimedwait(&signals, nullptr, &timeout);
      if (got == SIGINT || got == SIGTERM) {
        spdlog::info("signal {}: drain ended early", got);
        break;
      }
    }
  }
  spdlog::info("signal {}: shutting down", signal_number);
  service.BeginShutdown();
  if (health != nullptr) health->Shutdown();
  server->Shutdown(std::chrono::system_clock::now() +
                   std::chrono::milliseconds(static_cast<long>(shutdown_grace * 1000)));
  service.Stop();
  metrics.Stop();
  (*manager)->SetDamageListener(nullptr);  // the health service goes with the server
  spdlog::info("stopped");
  return 0;
}
