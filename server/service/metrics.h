// The server's state in Prometheus' text exposition format (version 0.0.4), as the metrics
// endpoint of scanclean-server (--metrics-listen, docs/server.md) serves it.
#ifndef SCANCLEAN_SERVER_SERVICE_METRICS_H_
#define SCANCLEAN_SERVER_SERVICE_METRICS_H_

#include <string>

namespace scanclean::service {

class ServiceCore;

// Edits and their latency, watchers, their queues and delivery latency, the other service
// counters, the memory budget, the process's resident memory, and per session (by id) its
// points and version. Thread-safe; reads the catalog, loads no session.
std::string RenderMetrics(ServiceCore& core);

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_METRICS_H_
