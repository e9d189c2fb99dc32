// The metrics endpoint of scanclean-server: GET /metrics over plain HTTP (cpp-httplib), the
// text the service renders. Only this file's implementation includes the HTTP library.
#ifndef SCANCLEAN_SERVER_METRICS_HTTP_H_
#define SCANCLEAN_SERVER_METRICS_HTTP_H_

#include <functional>
#include <memory>
#include <string>
#include <thread>

#include "absl/status/status.h"
#include "server/core/net_address.h"

namespace scanclean {

class MetricsHttpServer {
 public:
  MetricsHttpServer();
  ~MetricsHttpServer();  // stops
  MetricsHttpServer(const MetricsHttpServer&) = delete;
  MetricsHttpServer& operator=(const MetricsHttpServer&) = delete;

  // Binds `address` (port 0: any free port) and serves `render`'s text at /metrics on a
  // thread of its own; every other path is 404. Unavailable when the address cannot be bound.
  absl::Status Start(const HostPort& address, std::function<std::string()> render);
  // The bound port (after Start).
  int port() const { return port_; }
  // Stops serving and joins the thread. Idempotent.
  void Stop();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  std::thread thread_;
  int port_ = 0;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_METRICS_HTTP_H_
