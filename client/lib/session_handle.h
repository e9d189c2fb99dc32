// Client library over the scanclean.v1 wire API: a session handle and a watch stream that
// keeps a Replica current.
#ifndef SCANCLEAN_CLIENT_LIB_SESSION_HANDLE_H_
#define SCANCLEAN_CLIENT_LIB_SESSION_HANDLE_H_

#include <grpcpp/grpcpp.h>

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "client/lib/connect.h"
#include "client/lib/replica.h"
#include "scanclean/v1/scanclean.grpc.pb.h"
#include "server/core/brush.h"
#include "server/core/io/point_file.h"

namespace scanclean::client {

// The grpc::Status as an absl::Status (same code, same message).
absl::Status FromGrpcStatus(const grpc::Status& status);

struct ToolResult {
  std::uint64_t version = 0;
  std::uint64_t removed = 0;
  std::uint64_t changed = 0;
  std::uint64_t added = 0;
  std::uint64_t points = 0;
  double milliseconds = 0.0;
  // The tool's counters as the server reported them (ToolResponse.stats), by name.
  std::map<std::string, double> stats;
};

// Where a tool applies; kParams leaves it to the tool parameters (scope=, brush=).
struct Scope {
  enum class Kind { kParams, kAll, kBrush, kSelection };
  Kind kind = Kind::kParams;
  Brush brush;
  static Scope All() { return {Kind::kAll, {}}; }
  static Scope InBrush(const Brush& b) { return {Kind::kBrush, b}; }
  static Scope Selected() { return {Kind::kSelection, {}}; }
};

enum class SelectAction { kAdd, kSubtract, kClear, kInvert };

// A ClassifyOutliers answer, reassembled from its chunks. Scores are the wire's 16-bit fixed
// point (DequantizeScore in server/tools/outliers.h gives the value in [0, 1]).
struct OutlierPreview {
  std::uint64_t version = 0;       // session version the scores belong to
  std::uint64_t would_remove = 0;  // points the cut selects
  bool cached = false;             // answered from the session's score cache
  double milliseconds = 0.0;       // server time
  std::vector<std::uint32_t> ids;  // the scope's points, in the server's order
  std::vector<std::uint16_t> plane, miniball, reciprocity, statistical;
  std::vector<std::uint16_t> combined;  // empty unless asked for
  std::map<std::string, double> stats;  // what the classification chose (the tool's stats)
};

// Every tool of the server with its parameters (ListTools).
absl::StatusOr<std::vector<v1::ToolDescription>> ListTools(
    const std::shared_ptr<grpc::Channel>& channel);

// One session on a server. Cheap to copy (shares the channel and stub). Calls block; each
// takes an optional deadline.
class SessionHandle {
 public:
  using Params = std::map<std::string, std::string>;

  // A new empty session, or a generated test scan when `sample` is given.
  static absl::StatusOr<SessionHandle> Create(std::shared_ptr<grpc::Channel> channel,
                                              std::string name,
                                              const v1::SampleScan* sample = nullptr);
  // Streams a file's bytes (chunks of `chunk_bytes`) into a new session.
  static absl::StatusOr<SessionHandle> UploadFile(std::shared_ptr<grpc::Channel> channel,
                                                  const std::string& path, std::string name,
                                                  std::size_t chunk_bytes = 1u << 20);
  static absl::StatusOr<SessionHandle> UploadBytes(std::shared_ptr<grpc::Channel> channel,
                                                   std::string_view bytes, std::string file_name,
                                                   std::string name,
                                                   std::size_t chunk_bytes = 1u << 20);
  static absl::StatusOr<SessionHandle> Open(std::shared_ptr<grpc::Channel> channel,
                                            std::string id_or_name);

  const std::string& id() const { return id_; }
  const std::string& name() const { return name_; }
  // Selection owner sent with tool and selection calls (default: the server uses the peer).
  void set_client(std::string client) { client_ = std::move(client); }
  const std::string& client() const { return client_; }
  v1::ScanClean::Stub* stub() const { return stub_.get(); }
  const std::shared_ptr<grpc::Channel>& channel() const { return channel_; }

  absl::StatusOr<v1::SessionInfo> Info() const;
  absl::StatusOr<ToolResult> Apply(const std::string& tool, const Params& params = {},
                                   const Scope& scope = {}) const;
  absl::StatusOr<ToolResult> Undo() const;
  absl::StatusOr<ToolResult> Redo() const;
  // The outlier criteria of `scope` (the `outliers` tool's parameters: k, skip, weights,
  // mode, threshold | percent); nothing is removed. `with_combined` also fetches the
  // combined score. Every chunk's lengths are checked (DATA_LOSS otherwise).
  absl::StatusOr<OutlierPreview> ClassifyOutliers(const Params& params = {},
                                                  const Scope& scope = {},
                                                  bool with_combined = false) const;
  // Returns the selection's size after the action.
  absl::StatusOr<std::uint64_t> Select(SelectAction action, const Brush& brush = {}) const;
  // Tells the session's watchers that this client is here as `label`, with its brush where
  // `brush` says (null: none), or (`leave`) that it has gone. Returns the clients present.
  // RESOURCE_EXHAUSTED when called again within the server's minimum interval (50 ms).
  absl::StatusOr<std::uint32_t> UpdatePresence(const std::string& label, const Brush* brush,
                                               bool leave = false) const;
  // kUnknown picks the format from the path's extension.
  absl::Status DownloadToFile(const std::string& path, PointFormat format = PointFormat::kUnknown,
                              bool ascii = false) const;
  absl::StatusOr<std::string> DownloadBytes(PointFormat format, bool ascii = false) const;
  absl::Status Delete() const;

 private:
  SessionHandle(std::shared_ptr<grpc::Channel> channel, const v1::SessionInfo& info);

  std::shared_ptr<grpc::Channel> channel_;
  std::shared_ptr<v1::ScanClean::Stub> stub_;
  std::string id_;
  std::string name_;
  std::string client_;
};

// Appends one ClassifyOutliers message to `preview` (the first sets the header fields).
absl::Status AppendOutlierChunk(const v1::ClassifyOutliersChunk& chunk, bool first,
                                OutlierPreview* preview);

// The wire form of a tool request.
void FillToolRequest(std::string_view session, std::uint64_t request_id, const std::string& tool,
                     const SessionHandle::Params& params, const Scope& scope,
                     std::string_view client, v1::ToolRequest* out);

// A Watch stream read on a background thread into a Replica.
class WatchStream {
 public:
  WatchStream(std::shared_ptr<grpc::Channel> channel, std::string session,
              std::uint64_t from_version = 0);
  ~WatchStream();  // cancels and joins
  WatchStream(const WatchStream&) = delete;
  WatchStream& operator=(const WatchStream&) = delete;

  // Waits until the replica is ready at `version` (false on timeout or stream end).
  bool WaitForVersion(std::uint64_t version, std::chrono::milliseconds timeout);
  // Stops reading (the server's queue for this watcher then fills up) / reads again.
  void Pause();
  void Resume();
  void Cancel();

  // Runs `fn` with the replica under the stream's lock.
  void WithReplica(const std::function<void(const Replica&)>& fn) const;
  // Versions of the deltas received, in arrival order (each strictly +1 while live).
  std::vector<std::uint64_t> delta_versions() const;
  // The latest progress event of request `request_id` (any client's), if one came.
  std::optional<v1::ProgressEvent> progress(std::uint64_t request_id) const;
  // The clients present on the session, as the latest PresenceEvent listed them, and how many
  // PresenceEvents came.
  std::vector<v1::ClientPresence> presence() const;
  std::uint64_t presence_events() const;
  // The first error applying an event, or the stream's final status once it ended.
  absl::Status status() const;
  bool ended() const;

 private:
  void Run();

  std::unique_ptr<v1::ScanClean::Stub> stub_;
  std::string session_;
  std::uint64_t from_version_;
  grpc::ClientContext context_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  Replica replica_;
  std::vector<std::uint64_t> delta_versions_;
  std::map<std::uint64_t, v1::ProgressEvent> progress_;  // the latest few, by request id
  std::vector<v1::ClientPresence> presence_;
  std::uint64_t presence_events_ = 0;
  absl::Status status_;
  bool ended_ = false;
  bool paused_ = false;
  std::thread thread_;
};

}  // namespace scanclean::client

#endif  // SCANCLEAN_CLIENT_LIB_SESSION_HANDLE_H_
