// Options and counters of the gRPC service (what main.cc sets and tests read).
#ifndef SCANCLEAN_SERVER_SERVICE_SERVICE_OPTIONS_H_
#define SCANCLEAN_SERVER_SERVICE_SERVICE_OPTIONS_H_

#include <cstddef>
#include <cstdint>
#include <memory>

#include "server/core/io/point_file.h"
#include "server/core/memory_budget.h"
#include "server/service/auth.h"

namespace scanclean::service {

struct ServiceOptions {
  std::uint64_t max_upload_bytes = 4ull << 30;    // bytes of one uploaded file
  ReadLimits read_limits;                         // applied when parsing uploads
  std::size_t watch_queue_max_bytes = 64u << 20;  // unsent delta bytes per watcher
  std::size_t watch_queue_max_deltas = 512;       // unsent deltas per watcher
  // Open Watch streams per session; a Watch past it is RESOURCE_EXHAUSTED (0: no limit).
  std::size_t max_watchers_per_session = 64;
  std::size_t snapshot_chunk_points = 65536;    // points per snapshot PointChunk
  std::size_t download_chunk_bytes = 1u << 20;  // bytes per DownloadChunk
  int edit_max_in_flight = 16;                  // requests per Edit stream not yet answered
  int edit_threads = 0;                         // tool workers; 0 = hardware threads
  // Threads the worker pool grows to while every thread is busy (a long tool, a load), so
  // that short calls never wait for a thread; below edit_threads: edit_threads.
  int max_threads = 64;
  int session_readers = 2;  // downloads of one session encoded at the same time
  // Longest one tool run or classification may take on the server, seconds; 0 = no limit.
  // A run stopped by it fails with DEADLINE_EXCEEDED and changes nothing.
  double max_tool_seconds = 0.0;
  int io_threads = 2;                      // snapshot / delta packing workers
  double progress_min_interval_ms = 50.0;  // ProgressEvents per stage at most this often
  double progress_min_step = 0.05;         // ... unless the fraction grew this much
  double presence_min_interval_ms = 50.0;  // UpdatePresence per client at most this often
  double presence_timeout_ms = 30000.0;    // a client without updates this long is gone
  // Retries (docs/api.md): the answers of each client's last `request_window_per_client`
  // committed requests with a non-zero request_id on each session are kept, for at most
  // `request_window_clients` clients per session (least recently heard from forgotten first).
  std::size_t request_window_per_client = 64;
  std::size_t request_window_clients = 256;
  // Who may call what (docs/security.md); null: no authentication, every caller is an admin
  // that names itself in `client` fields.
  std::shared_ptr<const Authenticator> authenticator;
  // What requests reserve from before they allocate (docs/security.md, "Limits"); null: no
  // budget. Not owned; outlives the service.
  MemoryBudget* memory_budget = nullptr;
};

// Counters for tests and monitoring.
struct ServiceStats {
  std::size_t watchers = 0;                 // open Watch streams
  std::size_t watch_queued_bytes = 0;       // unsent delta bytes over all watchers, now
  std::size_t watch_queued_peak_bytes = 0;  // the largest value watch_queued_bytes reached
  std::uint64_t resyncs = 0;                // ResyncEvents sent
  std::uint64_t edits = 0;                  // committed tool edits, undos and redos
  std::uint64_t progress_events = 0;        // ProgressEvents published (before coalescing)
  std::uint64_t presence_updates = 0;       // UpdatePresence calls accepted
  // ClassifyOutliers calls and tool runs scoring outliers that classified (a neighbour search)
  // and that reused a session's cached scores instead.
  std::uint64_t outlier_classifications = 0;
  std::uint64_t outlier_scores_reused = 0;
};

}  // namespace scanclean::service

#endif  // SCANCLEAN_SERVER_SERVICE_SERVICE_OPTIONS_H_
