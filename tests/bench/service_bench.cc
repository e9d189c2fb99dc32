// Service benchmarks: a real server in this process on 127.0.0.1, real stubs over TCP, every
// client on its own connection. Prints one table per measurement and a summary with targets.
//
//   stroke latency   an eraser brush of ~10k points sent on one client's Edit stream, timed
//                    until a second client's Watch stream has received the delta; erase and
//                    undo alternate so every stroke hits a fresh region of an unchanged scan;
//                    200k- and 2M-point sessions.
//   edits/second     pipelined erase strokes (~500 points, disjoint regions) on one session
//                    with 1, 4 and 16 watchers, until every watcher holds every delta.
//   isolation        GetSession, Apply (erase + undo) and CreateSession on a 200k-point session
//                    and its watcher's delivery, idle and while `relax iterations=1000` runs
//                    on another session (--stall-seconds, default 60), as p99 ratios.
//   fan-out          erase strokes paced at 200/s on one session with 16 watchers: request
//                    written -> the last watcher read the delta.
//   upload/download  a binary PLY of ~1.5M points through Upload and Download, and the same
//                    session's Watch snapshot in slot order (what viewers get) and in id order.
//                    Wall and process CPU time (server and client share the process).
//
// Flags: --quick (fewer strokes, smaller sessions), --store (SQLite store in a temporary
// directory instead of memory only), --strokes N, --transfer-only (just upload/download),
// --stall-only (just the isolation measurement), --stall-seconds S.
#include <grpcpp/grpcpp.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <random>
#include <span>
#include <string>
#include <thread>
#include <vector>

#include "client/lib/replica.h"
#include "client/lib/session_handle.h"
#include "server/core/brush.h"
#include "server/core/cell_size.h"
#include "server/core/hash_grid.h"
#include "server/core/io/point_file.h"
#include "server/core/sample_scan.h"
#include "server/service/scanclean_service.h"
#include "server/session/session_manager.h"

namespace scanclean {
namespace {

using Clock = std::chrono::steady_clock;
using client::Scope;
using client::SessionHandle;

double Ms(Clock::duration d) { return std::chrono::duration<double, std::milli>(d).count(); }

// CPU time of this process (every thread: the server's and the client's), in ms.
double ProcessCpuMs() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec / 1e6;
}

[[noreturn]] void Die(const std::string& what) {
  std::fprintf(stderr, "service_bench: %s\n", what.c_str());
  std::exit(1);
}

template <typename T>
T Check(absl::StatusOr<T> v, const char* what) {
  if (!v.ok()) Die(std::string(what) + ": " + std::string(v.status().message()));
  return std::move(*v);
}

// --- Server ---------------------------------------------------------------------------------

class BenchServer {
 public:
  explicit BenchServer(const std::string& data_dir) {
    SessionManager::Options mo;
    mo.data_dir = data_dir;
    manager_ = Check(SessionManager::Open(mo), "open the session manager");
    service::ServiceOptions so;  // the server's defaults (as scanclean-server)
    service_ = std::make_unique<service::ScanCleanService>(manager_.get(), so);
    grpc::ServerBuilder builder;
    builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port_);
    builder.SetMaxReceiveMessageSize(16 << 20);
    builder.SetMaxSendMessageSize(64 << 20);
    builder.RegisterService(service_.get());
    server_ = builder.BuildAndStart();
    if (server_ == nullptr || port_ == 0) Die("cannot start the server");
  }
  ~BenchServer() {
    service_->BeginShutdown();
    server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(5));
    service_->Stop();
  }

  // A new TCP connection (channels with equal arguments would otherwise share one).
  std::shared_ptr<grpc::Channel> Connection() const {
    grpc::ChannelArguments args;
    args.SetMaxReceiveMessageSize(64 << 20);
    args.SetMaxSendMessageSize(64 << 20);
    args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
    auto channel = grpc::CreateCustomChannel("127.0.0.1:" + std::to_string(port_),
                                             grpc::InsecureChannelCredentials(), args);
    if (!channel->WaitForConnected(std::chrono::system_clock::now() + std::chrono::seconds(10))) {
      Die("cannot connect");
    }
    return channel;
  }
  service::ScanCleanService& service() { return *service_; }

 private:
  std::unique_ptr<SessionManager> manager_;
  std::unique_ptr<service::ScanCleanService> service_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
};

// --- A watching client ------------------------------------------------------------------------

// Reads one Watch stream on its own thread and notes when each delta arrived (the moment its
// message was read, before the replica applies it). Optionally keeps a Replica current.
class Watcher {
 public:
  Watcher(std::shared_ptr<grpc::Channel> channel, const std::string& session, bool apply)
      : stub_(v1::ScanClean::NewStub(channel)), apply_(apply) {
    request_.set_session(session);
    thread_ = std::thread([this] { Run(); });
  }
  ~Watcher() {
    context_.TryCancel();
    thread_.join();
  }

  bool WaitReady(std::chrono::seconds timeout) {
    std::unique_lock<std::mutex> lock(mu_);
    return cv_.wait_for(lock, timeout, [&] { return ready_ || ended_; }) && ready_;
  }
  // Arrival time of `version`'s delta (waits); false on timeout or end of stream.
  bool WaitVersion(std::uint64_t version, Clock::time_point* at,
                   std::chrono::seconds timeout = std::chrono::seconds(60)) {
    std::unique_lock<std::mutex> lock(mu_);
    const bool ok =
        cv_.wait_for(lock, timeout, [&] { return arrivals_.contains(version) || ended_; });
    auto it = arrivals_.find(version);
    if (!ok || it == arrivals_.end()) return false;
    if (at != nullptr) *at = it->second;
    return true;
  }
  // Deltas received so far are exactly base+1 .. base+n, and no resync happened.
  bool Contiguous(std::uint64_t base, std::uint64_t n) const {
    std::lock_guard<std::mutex> lock(mu_);
    if (resyncs_ != 0 || order_.size() != n) return false;
    for (std::uint64_t i = 0; i < n; ++i) {
      if (order_[i] != base + 1 + i) return false;
    }
    return true;
  }
  std::uint64_t progress_events() const {
    std::lock_guard<std::mutex> lock(mu_);
    return progress_;
  }
  void ResetLog() {
    std::lock_guard<std::mutex> lock(mu_);
    order_.clear();
    arrivals_.clear();
  }

 private:
  void Run() {
    auto reader = stub_->Watch(&context_, request_);
    v1::WatchEvent event;
    while (reader->Read(&event)) {
      const Clock::time_point now = Clock::now();
      if (apply_) {
        if (absl::Status s = replica_.Apply(event); !s.ok())
          Die("replica: " + std::string(s.message()));
      }
      std::lock_guard<std::mutex> lock(mu_);
      switch (event.event_case()) {
        case v1::WatchEvent::kSnapshotEnd:
          ready_ = true;
          break;
        case v1::WatchEvent::kDelta:
          arrivals_[event.delta().version()] = now;
          order_.push_back(event.delta().version());
          break;
        case v1::WatchEvent::kResync:
          ++resyncs_;
          break;
        case v1::WatchEvent::kProgress:
          ++progress_;
          break;
        default:
          break;
      }
      cv_.notify_all();
    }
    reader->Finish();
    std::lock_guard<std::mutex> lock(mu_);
    ended_ = true;
    cv_.notify_all();
  }

  std::unique_ptr<v1::ScanClean::Stub> stub_;
  v1::WatchRequest request_;
  grpc::ClientContext context_;
  const bool apply_;
  client::Replica replica_;  // touched by the reader thread only
  mutable std::mutex mu_;
  std::condition_variable cv_;
  bool ready_ = false;
  bool ended_ = false;
  std::uint64_t resyncs_ = 0;
  std::uint64_t progress_ = 0;
  std::map<std::uint64_t, Clock::time_point> arrivals_;
  std::vector<std::uint64_t> order_;
  std::thread thread_;
};

// --- Helpers ---------------------------------------------------------------------------------

v1::SampleScan Sample(std::uint64_t points, std::uint64_t seed) {
  v1::SampleScan s;
  s.set_shape(v1::SampleScan::SHAPE_SPHERE);  // unit sphere
  s.set_points(points);
  s.set_noise(0.002);
  s.set_uniform_outliers(0.01);
  s.set_seed(seed);
  return s;
}

// An ellipsoid brush of radius r centred on the unit sphere at direction `d`.
Brush BallOnSphere(const Eigen::Vector3d& d, double r) {
  Brush b;
  b.shape = BrushShape::kEllipsoid;
  b.center = d.normalized();
  b.half_extents = Eigen::Vector3d::Constant(r);
  return b;
}

// Radius of a ball centred on the unit sphere that holds about `want` of `n` surface points
// (the cap it cuts has area ~ pi r^2 of the sphere's 4 pi).
double RadiusFor(double want, double n) { return std::sqrt(4.0 * want / n); }

// `n` directions spread evenly over the sphere (a Fibonacci lattice).
std::vector<Eigen::Vector3d> SpreadDirections(int n) {
  std::vector<Eigen::Vector3d> out;
  const double golden = M_PI * (3.0 - std::sqrt(5.0));
  for (int i = 0; i < n; ++i) {
    const double z = 1.0 - 2.0 * (i + 0.5) / n;
    const double rho = std::sqrt(1.0 - z * z);
    out.emplace_back(rho * std::cos(golden * i), rho * std::sin(golden * i), z);
  }
  return out;
}

struct Percentiles {
  double p50 = 0, p90 = 0, p99 = 0, max = 0, mean = 0;
};

Percentiles Summarise(std::vector<double> v) {
  Percentiles p;
  if (v.empty()) return p;
  std::sort(v.begin(), v.end());
  auto at = [&](double q) {
    const std::size_t i = static_cast<std::size_t>(std::ceil(q * v.size())) - 1;
    return v[std::min(i, v.size() - 1)];
  };
  p.p50 = at(0.50);
  p.p90 = at(0.90);
  p.p99 = at(0.99);
  p.max = v.back();
  double sum = 0;
  for (double x : v) sum += x;
  p.mean = sum / v.size();
  return p;
}

void PrintRow(const char* what, const Percentiles& p) {
  std::printf("  %-34s %8.2f %8.2f %8.2f %8.2f %8.2f\n", what, p.p50, p.p90, p.p99, p.max, p.mean);
}

// --- Stroke latency --------------------------------------------------------------------------

struct StrokeResult {
  Percentiles erase;        // Edit request written -> the watcher read the delta
  Percentiles undo;         // Undo call started -> the watcher read the delta
  Percentiles erase_reply;  // Edit request written -> its response read by the editor
  Percentiles server_ms;    // the server's own tool + apply + store time
  double removed_mean = 0;
};

// One session with its editor (Edit stream) and its watcher, each on its own connection.
class StrokeRig {
 public:
  StrokeRig(BenchServer& server, std::uint64_t points) : points_(points) {
    std::printf("\nstroke latency, %llu-point session: creating...\n",
                static_cast<unsigned long long>(points));
    std::fflush(stdout);
    auto channel = server.Connection();
    const v1::SampleScan sample = Sample(points, 42);
    const Clock::time_point t_create = Clock::now();
    session_ = std::make_unique<SessionHandle>(
        Check(SessionHandle::Create(channel, "stroke-" + std::to_string(points), &sample),
              "create the session"));
    session_->set_client("editor");
    const double create_ms = Ms(Clock::now() - t_create);
    const Clock::time_point t_snap = Clock::now();
    watcher_ = std::make_unique<Watcher>(server.Connection(), session_->id(), /*apply=*/true);
    if (!watcher_->WaitReady(std::chrono::seconds(120))) Die("the watcher got no snapshot");
    std::printf("  created in %.0f ms, watcher snapshot in %.0f ms\n", create_ms,
                Ms(Clock::now() - t_snap));
    stub_ = v1::ScanClean::NewStub(channel);
    stream_ = stub_->Edit(&context_);
    radius_ = RadiusFor(10000, points);
  }
  ~StrokeRig() {
    stream_->WritesDone();
    stream_->Finish();
    watcher_.reset();
    session_->Delete().IgnoreError();
  }

  // One erase at a random place, then its undo (the scan is whole again afterwards).
  void Stroke(bool record) {
    const Brush brush =
        BallOnSphere(Eigen::Vector3d(gauss_(rng_), gauss_(rng_), gauss_(rng_)), radius_);
    v1::ToolRequest request;
    client::FillToolRequest(session_->id(), ++request_id_, "erase", {}, Scope::InBrush(brush),
                            "editor", &request);
    const Clock::time_point t0 = Clock::now();
    if (!stream_->Write(request)) Die("edit stream write");
    v1::ToolResponse response;
    if (!stream_->Read(&response)) Die("edit stream read");
    const Clock::time_point t_reply = Clock::now();
    if (response.error_code() != 0) Die("erase: " + response.error_message());
    if (response.version() != version_ + 1) Die("the erase removed nothing");
    version_ = response.version();
    Clock::time_point t_delta;
    if (!watcher_->WaitVersion(version_, &t_delta)) Die("the watcher missed a delta");
    const Clock::time_point t1 = Clock::now();
    absl::StatusOr<client::ToolResult> undone = session_->Undo();
    if (!undone.ok() || undone->version != version_ + 1) Die("undo failed");
    version_ = undone->version;
    Clock::time_point t_undo;
    if (!watcher_->WaitVersion(version_, &t_undo)) Die("the watcher missed an undo delta");
    if (!record) return;
    erase_.push_back(Ms(t_delta - t0));
    reply_.push_back(Ms(t_reply - t0));
    server_ms_.push_back(response.milliseconds());
    undo_.push_back(Ms(t_undo - t1));
    removed_ += response.removed();
  }

  StrokeResult Report(int warmup) const {
    StrokeResult result;
    result.erase = Summarise(erase_);
    result.undo = Summarise(undo_);
    result.erase_reply = Summarise(reply_);
    result.server_ms = Summarise(server_ms_);
    result.removed_mean = removed_ / std::max<std::size_t>(1, erase_.size());
    std::printf(
        "\nstroke latency, %llu-point session: %zu strokes (+%d warm-up), brush radius "
        "%.3f, %.0f points erased per stroke\n",
        static_cast<unsigned long long>(points_), erase_.size(), warmup, radius_,
        result.removed_mean);
    std::printf("  %-34s %8s %8s %8s %8s %8s\n", "milliseconds", "p50", "p90", "p99", "max",
                "mean");
    PrintRow("erase: request -> watcher delta", result.erase);
    PrintRow("erase: request -> editor reply", result.erase_reply);
    PrintRow("erase: server tool+apply+store", result.server_ms);
    PrintRow("undo:  call -> watcher delta", result.undo);
    return result;
  }

 private:
  const std::uint64_t points_;
  std::unique_ptr<SessionHandle> session_;
  std::unique_ptr<Watcher> watcher_;
  std::unique_ptr<v1::ScanClean::Stub> stub_;
  grpc::ClientContext context_;
  std::unique_ptr<grpc::ClientReaderWriter<v1::ToolRequest, v1::ToolResponse>> stream_;
  double radius_ = 0;
  std::mt19937_64 rng_{7};
  std::normal_distribution<double> gauss_;
  std::uint64_t request_id_ = 0;
  std::uint64_t version_ = 0;
  std::vector<double> erase_, undo_, reply_, server_ms_;
  double removed_ = 0;
};

// --- Edits per second ------------------------------------------------------------------------

struct ThroughputResult {
  int watchers = 0;
  int edits = 0;
  double seconds = 0;
  double per_second = 0;
  bool all_delivered = false;
};

ThroughputResult EditsPerSecond(BenchServer& server, std::uint64_t points, int watchers, int edits,
                                int round) {
  auto editor_channel = server.Connection();
  const v1::SampleScan sample = Sample(points, 100 + watchers);
  SessionHandle session =
      Check(SessionHandle::Create(editor_channel,
                                  "rate-" + std::to_string(watchers) + "-" + std::to_string(round),
                                  &sample),
            "create the session");
  std::vector<std::unique_ptr<Watcher>> ws;
  for (int i = 0; i < watchers; ++i) {
    ws.push_back(std::make_unique<Watcher>(server.Connection(), session.id(), /*apply=*/false));
  }
  for (auto& w : ws) {
    if (!w->WaitReady(std::chrono::seconds(120))) Die("a watcher got no snapshot");
  }
  // Disjoint regions: one stroke per lattice direction, ~500 points each.
  const std::vector<Eigen::Vector3d> dirs = SpreadDirections(edits);
  const double r = 0.45 * std::sqrt(4.0 * M_PI / edits);
  std::vector<v1::ToolRequest> requests(edits);
  for (int i = 0; i < edits; ++i) {
    client::FillToolRequest(session.id(), i + 1, "erase", {},
                            Scope::InBrush(BallOnSphere(dirs[i], r)), "editor", &requests[i]);
  }
  auto stub = v1::ScanClean::NewStub(editor_channel);
  grpc::ClientContext context;
  auto stream = stub->Edit(&context);
  const Clock::time_point t0 = Clock::now();
  std::thread writer([&] {
    for (const auto& request : requests) {
      if (!stream->Write(request)) break;
    }
    stream->WritesDone();
  });
  std::uint64_t last = 0;
  int answered = 0;
  v1::ToolResponse response;
  while (stream->Read(&response)) {
    if (response.error_code() != 0) Die("erase: " + response.error_message());
    last = std::max<std::uint64_t>(last, response.version());
    ++answered;
  }
  writer.join();
  stream->Finish();
  if (answered != edits || last != static_cast<std::uint64_t>(edits)) {
    Die("not every stroke committed a delta");
  }
  Clock::time_point t_end = t0;
  for (auto& w : ws) {
    Clock::time_point at;
    if (!w->WaitVersion(last, &at)) Die("a watcher missed the last delta");
    t_end = std::max(t_end, at);
  }
  ThroughputResult result;
  result.watchers = watchers;
  result.edits = edits;
  result.seconds = std::chrono::duration<double>(t_end - t0).count();
  result.per_second = edits / result.seconds;
  result.all_delivered = true;
  for (auto& w : ws) result.all_delivered = result.all_delivered && w->Contiguous(0, last);
  ws.clear();
  session.Delete().IgnoreError();
  std::printf(
      "  %2d watcher(s): %d edits (r %.3f) in %.3f s = %7.1f edits/s, every delta to "
      "every watcher: %s\n",
      watchers, edits, r, result.seconds, result.per_second, result.all_delivered ? "yes" : "NO");
  std::fflush(stdout);
  return result;
}

// --- Upload and download ---------------------------------------------------------------------

struct TransferResult {
  double megabytes = 0;
  // Medians of the runs.
  double upload_wire_mb_s = 0;  // bytes into the server's buffer
  double upload_mb_s = 0;       // client-side wall time until the session exists
  double download_mb_s = 0;
  double upload_server_ms = 0;
  double parse_ms = 0;          // in-process reference: parsing the same bytes
  double encode_ms = 0;         // in-process reference: writing them
  double create_ms = 0;         // in-process reference: a session over the parsed points
  double cell_estimate_ms = 0;  // ... of which: EstimateCellSize
  double grid_build_ms = 0;     // ... and HashGrid::Build
  double copy_ms = 0;           // copying the PointSet (what a snapshot costs at least)
  double download_cpu_ms = 0;   // process CPU per download
  // Watch snapshots of the uploaded session (point chunk bytes over wall time), medians.
  double watch_megabytes = 0;
  double watch_slot_mb_s = 0, watch_slot_cpu_ms = 0;  // WatchRequest.id_order = false
  double watch_id_mb_s = 0, watch_id_cpu_ms = 0;      // id_order = true
};

struct SnapshotTiming {
  double ms = 0;
  double cpu_ms = 0;
  double megabytes = 0;  // serialized size of the point chunks
  std::size_t points = 0;
};

// Reads one Watch stream from version 0 until its snapshot has ended.
SnapshotTiming TimeWatchSnapshot(v1::ScanClean::Stub* stub, const std::string& session,
                                 bool id_order) {
  grpc::ClientContext context;
  v1::WatchRequest request;
  request.set_session(session);
  request.set_id_order(id_order);
  SnapshotTiming out;
  const double cpu0 = ProcessCpuMs();
  const Clock::time_point t0 = Clock::now();
  auto reader = stub->Watch(&context, request);
  v1::WatchEvent event;
  std::size_t bytes = 0;
  bool ended = false;
  while (!ended && reader->Read(&event)) {
    if (event.has_snapshot_points()) {
      bytes += event.snapshot_points().ByteSizeLong();
      out.points += event.snapshot_points().count();
    }
    ended = event.has_snapshot_end();
  }
  out.ms = Ms(Clock::now() - t0);
  out.cpu_ms = ProcessCpuMs() - cpu0;
  out.megabytes = bytes / 1e6;
  context.TryCancel();
  reader->Finish();
  if (!ended) Die("the watch stream ended before its snapshot did");
  return out;
}

TransferResult Transfer(BenchServer& server, std::uint64_t points, int runs) {
  SampleScanOptions o;
  o.points = points;
  o.noise = 0.002;
  o.uniform_outliers = 0.01;
  o.seed = 9;
  const PointSet set = Check(MakeSampleScan(o), "generate the scan");
  WriteOptions wo;
  wo.format = PointFormat::kPly;
  Clock::time_point t = Clock::now();
  const std::string ply = Check(WritePointBuffer(set, PointFormat::kPly, wo), "write the PLY");
  TransferResult result;
  result.encode_ms = Ms(Clock::now() - t);
  t = Clock::now();
  ReadOptions ro;
  ro.format = PointFormat::kPly;
  Check(ReadPointBuffer(std::span<const std::uint8_t>(
                            reinterpret_cast<const std::uint8_t*>(ply.data()), ply.size()),
                        "bench.ply", ro),
        "parse the PLY");
  result.parse_ms = Ms(Clock::now() - t);
  result.megabytes = ply.size() / 1e6;
  {
    // In-process reference for the server's work after the bytes arrived: a session over the
    // parsed points (hash grid and all) in a memory-only manager.
    auto manager = Check(SessionManager::Open({}), "open a reference manager");
    PointSet copy = set;
    t = Clock::now();
    auto reference =
        Check(manager->Create("reference", std::move(copy)), "create a reference session");
    result.create_ms = Ms(Clock::now() - t);
    // What a snapshot costs in each order (the session is in spatial slot order), 3 times each.
    for (int rep = 0; rep < 3; ++rep) {
      for (Session::SnapshotOrder order :
           {Session::SnapshotOrder::kIds, Session::SnapshotOrder::kSlots}) {
        const double cpu0 = ProcessCpuMs();
        t = Clock::now();
        const std::size_t n = reference->Snapshot(order).first.size();
        std::printf("  in-process Snapshot(%s) of %zu points: %.0f ms wall, %.0f ms CPU\n",
                    order == Session::SnapshotOrder::kIds ? "kIds" : "kSlots", n,
                    Ms(Clock::now() - t), ProcessCpuMs() - cpu0);
      }
    }
    t = Clock::now();
    const float cell = EstimateCellSize(set);
    result.cell_estimate_ms = Ms(Clock::now() - t);
    HashGrid grid(2.0f * cell);
    t = Clock::now();
    grid.Build(set);
    result.grid_build_ms = Ms(Clock::now() - t);
    t = Clock::now();
    PointSet again = set;
    result.copy_ms = Ms(Clock::now() - t);
  }
  std::printf(
      "\nupload/download: binary PLY of %zu points, %.1f MB (in-process reference: write "
      "%.0f ms, parse %.0f ms, session create %.0f ms = cell size estimate %.0f + grid "
      "build %.0f + rest; point set copy %.0f ms)\n",
      set.size(), result.megabytes, result.encode_ms, result.parse_ms, result.create_ms,
      result.cell_estimate_ms, result.grid_build_ms, result.copy_ms);
  auto channel = server.Connection();
  auto stub = v1::ScanClean::NewStub(channel);
  const std::size_t piece = 1u << 20;
  std::vector<double> wire_rates, up_rates, down_rates, down_cpu;
  std::vector<double> slot_rates, slot_cpu, id_rates, id_cpu;
  for (int i = 0; i < runs; ++i) {
    // Upload, wire only: the same bytes under a header announcing one byte more. The server
    // buffers every piece and rejects the upload once the stream ends, before parsing, so the
    // call's time is the transfer into the server's buffer.
    double wire_ms = 0;
    {
      const Clock::time_point w0 = Clock::now();
      grpc::ClientContext context;
      v1::UploadResponse response;
      auto writer = stub->Upload(&context, &response);
      v1::UploadRequest header;
      header.mutable_header()->set_name("wire-" + std::to_string(i));
      header.mutable_header()->set_file_name("bench.ply");
      header.mutable_header()->set_total_bytes(ply.size() + 1);
      bool ok = writer->Write(header);
      v1::UploadRequest part;
      for (std::size_t offset = 0; ok && offset < ply.size(); offset += piece) {
        part.set_data(ply.data() + offset, std::min(piece, ply.size() - offset));
        ok = writer->Write(part);
      }
      writer->WritesDone();
      const grpc::Status st = writer->Finish();
      wire_ms = Ms(Clock::now() - w0);
      if (st.error_code() != grpc::StatusCode::INVALID_ARGUMENT ||
          st.error_message().find("announced") == std::string::npos) {
        Die("the size-mismatch upload was not rejected as expected: " + st.error_message());
      }
    }
    wire_rates.push_back(result.megabytes / (wire_ms / 1e3));

    // Upload: time until the last piece is handed to gRPC, and until the session exists.
    const Clock::time_point t0 = Clock::now();
    grpc::ClientContext up_context;
    v1::UploadResponse up_response;
    auto writer = stub->Upload(&up_context, &up_response);
    v1::UploadRequest header;
    header.mutable_header()->set_name("upload-" + std::to_string(i));
    header.mutable_header()->set_file_name("bench.ply");
    header.mutable_header()->set_total_bytes(ply.size());
    bool ok = writer->Write(header);
    v1::UploadRequest part;
    for (std::size_t offset = 0; ok && offset < ply.size(); offset += piece) {
      part.set_data(ply.data() + offset, std::min(piece, ply.size() - offset));
      ok = writer->Write(part);
    }
    writer->WritesDone();
    const Clock::time_point t_sent = Clock::now();
    if (grpc::Status st = writer->Finish(); !st.ok()) Die("upload: " + st.error_message());
    const Clock::time_point t_up = Clock::now();
    SessionHandle session = Check(SessionHandle::Open(channel, up_response.session().id()), "open");

    // Download: time to the first chunk (snapshot + encode on the server), then the rest.
    grpc::ClientContext down_context;
    v1::DownloadRequest down_request;
    down_request.set_session(session.id());
    down_request.set_format(v1::FILE_FORMAT_PLY);
    const Clock::time_point d0 = Clock::now();
    const double down_cpu0 = ProcessCpuMs();
    auto reader = stub->Download(&down_context, down_request);
    std::string back;
    v1::DownloadChunk chunk;
    Clock::time_point d_first = d0;
    bool first = true;
    while (reader->Read(&chunk)) {
      if (first) {
        d_first = Clock::now();
        back.reserve(chunk.total_bytes());
        first = false;
      }
      back.append(chunk.data());
    }
    if (grpc::Status st = reader->Finish(); !st.ok()) Die("download: " + st.error_message());
    const Clock::time_point d_end = Clock::now();
    down_cpu.push_back(ProcessCpuMs() - down_cpu0);
    if (back.size() < ply.size() / 2) Die("the download is too short");
    const double up = Ms(t_up - t0), down = Ms(d_end - d0);
    std::printf(
        "  run %d: upload wire %.0f ms = %.0f MB/s; upload with parse + session %.0f ms = "
        "%.0f MB/s (pieces sent %.0f ms, server total %.0f ms); download %.1f MB in %.0f ms "
        "= %.0f MB/s (first chunk %.0f ms)\n",
        i + 1, wire_ms, result.megabytes / (wire_ms / 1e3), up, result.megabytes / (up / 1e3),
        Ms(t_sent - t0), up_response.milliseconds(), back.size() / 1e6, down,
        back.size() / 1e6 / (down / 1e3), Ms(d_first - d0));
    std::fflush(stdout);
    up_rates.push_back(result.megabytes / (up / 1e3));
    down_rates.push_back(back.size() / 1e6 / (down / 1e3));
    // Watch snapshots of the same session, the two orders alternating between runs.
    for (bool id_order : {i % 2 == 1, i % 2 == 0}) {
      const SnapshotTiming w = TimeWatchSnapshot(stub.get(), session.id(), id_order);
      if (w.points != set.size()) Die("the watch snapshot is incomplete");
      result.watch_megabytes = w.megabytes;
      (id_order ? id_rates : slot_rates).push_back(w.megabytes / (w.ms / 1e3));
      (id_order ? id_cpu : slot_cpu).push_back(w.cpu_ms);
      std::printf(
          "  run %d: watch snapshot in %s order, %.1f MB in %.0f ms = %.0f MB/s, process "
          "CPU %.0f ms\n",
          i + 1, id_order ? "id" : "slot", w.megabytes, w.ms, w.megabytes / (w.ms / 1e3), w.cpu_ms);
    }
    std::fflush(stdout);
    session.Delete().IgnoreError();
  }
  result.upload_wire_mb_s = Summarise(wire_rates).p50;
  result.upload_mb_s = Summarise(up_rates).p50;
  result.download_mb_s = Summarise(down_rates).p50;
  result.download_cpu_ms = Summarise(down_cpu).p50;
  result.watch_slot_mb_s = Summarise(slot_rates).p50;
  result.watch_slot_cpu_ms = Summarise(slot_cpu).p50;
  result.watch_id_mb_s = Summarise(id_rates).p50;
  result.watch_id_cpu_ms = Summarise(id_cpu).p50;
  return result;
}

// --- Fan-out at a paced rate --------------------------------------------------------------------

struct FanoutResult {
  int watchers = 0;
  int edits = 0;
  double target_rate = 0;
  double achieved_rate = 0;  // edits committed per second while they were sent
  Percentiles latency;       // request written -> the last watcher read its delta
};

// Erase strokes (~500 points, disjoint regions) sent at `rate` per second on one Edit stream
// to a session with `watchers` watchers; per stroke, the time from writing the request to the
// moment the last watcher has read the delta.
FanoutResult PacedFanout(BenchServer& server, std::uint64_t points, int watchers, double rate,
                         int edits) {
  auto editor_channel = server.Connection();
  const v1::SampleScan sample = Sample(points, 300 + watchers);
  SessionHandle session =
      Check(SessionHandle::Create(editor_channel, "fanout-" + std::to_string(watchers), &sample),
            "create the session");
  std::vector<std::unique_ptr<Watcher>> ws;
  for (int i = 0; i < watchers; ++i) {
    ws.push_back(std::make_unique<Watcher>(server.Connection(), session.id(), /*apply=*/false));
  }
  for (auto& w : ws) {
    if (!w->WaitReady(std::chrono::seconds(120))) Die("a watcher got no snapshot");
  }
  const std::vector<Eigen::Vector3d> dirs = SpreadDirections(edits);
  const double r = 0.45 * std::sqrt(4.0 * M_PI / edits);
  std::vector<v1::ToolRequest> requests(edits);
  for (int i = 0; i < edits; ++i) {
    client::FillToolRequest(session.id(), i + 1, "erase", {},
                            Scope::InBrush(BallOnSphere(dirs[i], r)), "editor", &requests[i]);
  }
  auto stub = v1::ScanClean::NewStub(editor_channel);
  grpc::ClientContext context;
  auto stream = stub->Edit(&context);
  std::vector<Clock::time_point> sent(edits);
  const Clock::time_point t0 = Clock::now();
  std::thread writer([&] {
    for (int i = 0; i < edits; ++i) {
      std::this_thread::sleep_until(t0 + std::chrono::duration_cast<Clock::duration>(
                                             std::chrono::duration<double>(i / rate)));
      sent[i] = Clock::now();
      if (!stream->Write(requests[i])) break;
    }
    stream->WritesDone();
  });
  int answered = 0;
  v1::ToolResponse response;
  while (stream->Read(&response)) {
    if (response.error_code() != 0) Die("erase: " + response.error_message());
    if (response.version() != static_cast<std::uint64_t>(answered + 1)) {
      Die("a paced stroke removed nothing");
    }
    ++answered;
  }
  writer.join();
  stream->Finish();
  std::vector<double> latency;
  Clock::time_point last_commit = t0;
  for (int i = 0; i < edits; ++i) {
    Clock::time_point latest = sent[i];
    for (auto& w : ws) {
      Clock::time_point at;
      if (!w->WaitVersion(i + 1, &at)) Die("a watcher missed a delta");
      latest = std::max(latest, at);
    }
    latency.push_back(Ms(latest - sent[i]));
    last_commit = std::max(last_commit, latest);
  }
  FanoutResult result;
  result.watchers = watchers;
  result.edits = edits;
  result.target_rate = rate;
  result.achieved_rate = edits / std::chrono::duration<double>(last_commit - t0).count();
  result.latency = Summarise(latency);
  std::printf(
      "  %d watchers, %d strokes at %.0f/s: %.0f/s delivered; request -> all watchers p50 "
      "%.2f ms, p90 %.2f, p99 %.2f, max %.2f\n",
      watchers, edits, rate, result.achieved_rate, result.latency.p50, result.latency.p90,
      result.latency.p99, result.latency.max);
  std::fflush(stdout);
  ws.clear();
  session.Delete().IgnoreError();
  return result;
}

// --- Isolation: calls on one session while a long tool runs on another -----------------------

struct CallTimes {
  std::vector<double> get, apply, create, watch;
};

struct StallResult {
  Percentiles idle_get, busy_get, idle_apply, busy_apply, idle_create, busy_create, idle_watch,
      busy_watch;
  double tool_seconds = 0;
  int calls = 0;
};

// One round of calls on `other` (with its watcher): GetSession; an erase, timed to its reply
// and to the watcher's delta, and its undo; CreateSession of a small sample and its deletion.
void OtherSessionRound(BenchServer& server, SessionHandle& other, Watcher& watcher,
                       std::uint64_t* version, std::mt19937_64& rng, CallTimes* t) {
  std::normal_distribution<double> g(0.0, 1.0);
  Clock::time_point t0 = Clock::now();
  if (!other.Info().ok()) Die("GetSession failed");
  t->get.push_back(Ms(Clock::now() - t0));
  const Brush brush = BallOnSphere(Eigen::Vector3d(g(rng), g(rng), g(rng)), 0.02);
  t0 = Clock::now();
  absl::StatusOr<client::ToolResult> erased = other.Apply("erase", {}, Scope::InBrush(brush));
  if (!erased.ok()) Die("Apply failed: " + std::string(erased.status().message()));
  t->apply.push_back(Ms(Clock::now() - t0));
  if (erased->version != *version) {
    *version = erased->version;
    Clock::time_point at;
    if (!watcher.WaitVersion(*version, &at)) Die("the watcher missed a delta");
    t->watch.push_back(Ms(at - t0));
    absl::StatusOr<client::ToolResult> undone = other.Undo();
    if (!undone.ok()) Die("undo failed");
    *version = undone->version;
  }
  static int created = 0;
  const v1::SampleScan sample = Sample(2000, 900 + created);
  t0 = Clock::now();
  absl::StatusOr<SessionHandle> fresh = SessionHandle::Create(
      server.Connection(), "stall-create-" + std::to_string(created++), &sample);
  if (!fresh.ok()) Die("CreateSession failed");
  t->create.push_back(Ms(Clock::now() - t0));
  fresh->Delete().IgnoreError();
}

// `seconds` of calls on a 200k-point session with nothing else running (half before, half
// after), and as long with `relax iterations=1000` running on another `busy_points`-point
// session; the tool is cancelled afterwards (it would run for many minutes).
StallResult Stall(BenchServer& server, std::uint64_t busy_points, double seconds) {
  auto channel = server.Connection();
  const v1::SampleScan busy_sample = Sample(busy_points, 501);
  const v1::SampleScan other_sample = Sample(200000, 502);
  SessionHandle busy = Check(SessionHandle::Create(channel, "stall-busy", &busy_sample), "busy");
  SessionHandle other =
      Check(SessionHandle::Create(server.Connection(), "stall-other", &other_sample), "other");
  Watcher watcher(server.Connection(), other.id(), /*apply=*/false);
  Watcher busy_watcher(server.Connection(), busy.id(), /*apply=*/false);
  if (!watcher.WaitReady(std::chrono::seconds(120)) ||
      !busy_watcher.WaitReady(std::chrono::seconds(120))) {
    Die("a watcher got no snapshot");
  }
  std::uint64_t version = 0;
  std::mt19937_64 rng(77);
  CallTimes idle, loaded;
  auto run_for = [&](double s, CallTimes* t) {
    const Clock::time_point end = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                                     std::chrono::duration<double>(s));
    while (Clock::now() < end) OtherSessionRound(server, other, watcher, &version, rng, t);
  };
  run_for(seconds / 2, &idle);
  grpc::ClientContext relax_context;
  std::atomic<bool> relax_done{false};
  const Clock::time_point t_tool = Clock::now();
  std::thread relax([&] {
    v1::ToolRequest request;
    client::FillToolRequest(busy.id(), 1, "relax", {{"iterations", "1000"}}, Scope::All(), "",
                            &request);
    v1::ToolResponse response;
    auto stub = v1::ScanClean::NewStub(channel);
    stub->Apply(&relax_context, request, &response);
    relax_done = true;
  });
  while (busy_watcher.progress_events() == 0)
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  run_for(seconds, &loaded);
  const bool still_running = !relax_done.load();
  relax_context.TryCancel();
  relax.join();
  StallResult result;
  result.tool_seconds = std::chrono::duration<double>(Clock::now() - t_tool).count();
  if (!still_running) Die("the long tool ended before the measurement did");
  run_for(seconds / 2, &idle);
  result.idle_get = Summarise(idle.get);
  result.busy_get = Summarise(loaded.get);
  result.idle_apply = Summarise(idle.apply);
  result.busy_apply = Summarise(loaded.apply);
  result.idle_create = Summarise(idle.create);
  result.busy_create = Summarise(loaded.create);
  result.idle_watch = Summarise(idle.watch);
  result.busy_watch = Summarise(loaded.watch);
  result.calls = static_cast<int>(loaded.get.size());
  std::printf(
      "\nisolation: calls on a 200k-point session, idle and while relax iterations=1000 runs "
      "on a %llu-point session (%.0f s; %d rounds while it ran)\n",
      static_cast<unsigned long long>(busy_points), result.tool_seconds, result.calls);
  std::printf("  %-34s %8s %8s %8s %8s %8s\n", "milliseconds", "p50", "p90", "p99", "max", "mean");
  PrintRow("GetSession, idle", result.idle_get);
  PrintRow("GetSession, tool running", result.busy_get);
  PrintRow("Apply erase, idle", result.idle_apply);
  PrintRow("Apply erase, tool running", result.busy_apply);
  PrintRow("CreateSession 2k, idle", result.idle_create);
  PrintRow("CreateSession 2k, tool running", result.busy_create);
  PrintRow("erase -> watcher delta, idle", result.idle_watch);
  PrintRow("erase -> watcher delta, tool running", result.busy_watch);
  std::fflush(stdout);
  busy.Delete().IgnoreError();
  other.Delete().IgnoreError();
  return result;
}

const char* Verdict(bool ok) { return ok ? "ok" : "MISSED"; }

int Main(int argc, char** argv) {
  bool quick = false, store = false, transfer_only = false, stall_only = false;
  int strokes = 200;
  double stall_seconds = 60.0;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--quick") {
      quick = true;
      strokes = 40;
    } else if (a == "--store") {
      store = true;
    } else if (a == "--transfer-only") {
      transfer_only = true;
    } else if (a == "--strokes" && i + 1 < argc) {
      strokes = std::max(1, std::atoi(argv[++i]));
    } else if (a == "--stall-only") {
      stall_only = true;
    } else if (a == "--stall-seconds" && i + 1 < argc) {
      stall_seconds = std::max(1.0, std::atof(argv[++i]));
    } else {
      std::fprintf(stderr,
                   "usage: service_bench [--quick] [--store] [--strokes N] [--transfer-only] "
                   "[--stall-only] [--stall-seconds S]\n");
      return 2;
    }
  }
  // The server logs every edit at info; SCANCLEAN_BENCH_LOG=info shows them.
  const char* log_level = std::getenv("SCANCLEAN_BENCH_LOG");
  spdlog::set_level(log_level != nullptr ? spdlog::level::from_str(log_level)
                                         : spdlog::level::warn);
  std::string data_dir;
  if (store) {
    data_dir = (std::filesystem::temp_directory_path() /
                ("scanclean-service-bench-" + std::to_string(::getpid())))
                   .string();
    std::filesystem::create_directories(data_dir);
  }
  const Clock::time_point start = Clock::now();
  std::printf(
      "service_bench: in-process server on 127.0.0.1 (TCP), store: %s, %u hardware "
      "threads\n",
      store ? "SQLite (temporary directory)" : "memory", std::thread::hardware_concurrency());
  StrokeResult small, large;
  ThroughputResult rate[3];
  TransferResult transfer;
  FanoutResult fanout;
  StallResult stall;
  const bool streams = !transfer_only && !stall_only;
  {
    BenchServer server(data_dir);
    const std::uint64_t small_n = 200000, large_n = quick ? 1000000 : 2000000;
    if (!transfer_only) {
      stall = Stall(server, quick ? 100000 : 200000,
                    quick ? std::min(stall_seconds, 10.0) : stall_seconds);
    }
    if (streams) {
      // Both sessions live side by side and their strokes alternate, so that load from
      // elsewhere on the machine affects both alike.
      StrokeRig small_rig(server, small_n);
      StrokeRig large_rig(server, large_n);
      const int warmup = 10;
      for (int i = 0; i < warmup + strokes; ++i) {
        small_rig.Stroke(i >= warmup);
        large_rig.Stroke(i >= warmup);
      }
      small = small_rig.Report(warmup);
      large = large_rig.Report(warmup);
    }
    if (streams) {
      std::printf(
          "\nedits per second, one %llu-point session, pipelined erase strokes (median "
          "of the rounds is used):\n",
          static_cast<unsigned long long>(small_n));
    }
    const int counts[3] = {1, 4, 16};
    const int rounds = !streams ? 0 : quick ? 1 : 7;
    // Rounds interleave the watcher counts (1, 4, 16, 1, 4, 16, ...) for the same reason.
    std::vector<ThroughputResult> runs[3];
    for (int k = 0; k < rounds; ++k) {
      for (int i = 0; i < 3; ++i) {
        runs[i].push_back(EditsPerSecond(server, small_n, counts[i], quick ? 100 : 300, k));
      }
    }
    for (int i = 0; i < 3; ++i) {
      std::sort(runs[i].begin(), runs[i].end(),
                [](const auto& a, const auto& b) { return a.per_second < b.per_second; });
      if (runs[i].empty()) continue;
      rate[i] = runs[i][runs[i].size() / 2];  // the median round
      for (const auto& r : runs[i]) {
        rate[i].all_delivered = rate[i].all_delivered && r.all_delivered;
      }
    }
    if (streams) {
      std::printf("\nfan-out: paced erase strokes on one %llu-point session:\n",
                  static_cast<unsigned long long>(small_n));
      fanout = PacedFanout(server, small_n, 16, 200.0, quick ? 200 : 1000);
    }
    if (!stall_only) transfer = Transfer(server, quick ? 1000000 : 1500000, 5);
  }
  if (store) std::filesystem::remove_all(data_dir);

  const double ratio = large.erase.p50 / std::max(1e-9, small.erase.p50);
  const double rate_ratio = rate[2].per_second / std::max(1e-9, rate[0].per_second);
  std::printf("\n==== summary (%.0f s) ====\n",
              std::chrono::duration<double>(Clock::now() - start).count());
  if (!transfer_only) {
    auto ratio_of = [](const Percentiles& busy, const Percentiles& idle) {
      return busy.p99 / std::max(1e-9, idle.p99);
    };
    const double worst_ratio = std::max({ratio_of(stall.busy_get, stall.idle_get),
                                         ratio_of(stall.busy_apply, stall.idle_apply),
                                         ratio_of(stall.busy_create, stall.idle_create),
                                         ratio_of(stall.busy_watch, stall.idle_watch)});
    std::printf(
        "  isolation: p99 with a %.0f s tool on another session / idle: GetSession %.2f, "
        "Apply %.2f, CreateSession %.2f, watcher %.2f   target <= 2: %s\n",
        stall.tool_seconds, ratio_of(stall.busy_get, stall.idle_get),
        ratio_of(stall.busy_apply, stall.idle_apply),
        ratio_of(stall.busy_create, stall.idle_create),
        ratio_of(stall.busy_watch, stall.idle_watch), Verdict(worst_ratio <= 2.0));
  }
  if (streams) {
    const char* store_note = store ? " (store on: worst < 50)" : "";
    std::printf(
        "  stroke 200k  p50 %6.2f ms  p90 %6.2f  p99 %6.2f  worst %6.2f   target p50 < 10, "
        "p99 < 25%s: %s\n",
        small.erase.p50, small.erase.p90, small.erase.p99, small.erase.max, store_note,
        Verdict(small.erase.p50 < 10 && small.erase.p99 < 25 && (!store || small.erase.max < 50)));
    std::printf(
        "  stroke %s   p50 %6.2f ms  p90 %6.2f  p99 %6.2f  worst %6.2f   target p50 < 10, "
        "p99 < 25%s: %s\n",
        quick ? "1M " : "2M ", large.erase.p50, large.erase.p90, large.erase.p99, large.erase.max,
        store_note,
        Verdict(large.erase.p50 < 10 && large.erase.p99 < 25 && (!store || large.erase.max < 50)));
    std::printf(
        "  fan-out 16 watchers at %.0f/s: %.0f/s delivered, request -> all watchers p99 %.2f ms"
        "   target >= 200/s, p99 < 50: %s\n",
        fanout.target_rate, fanout.achieved_rate, fanout.latency.p99,
        Verdict(fanout.achieved_rate >= 0.98 * fanout.target_rate && fanout.latency.p99 < 50));
    std::printf("  stroke large/200k p50 ratio %.2f                      target <= 1.5: %s\n",
                ratio, Verdict(ratio <= 1.5));
    std::printf(
        "  edits/s  1 watcher %.0f, 4 watchers %.0f, 16 watchers %.0f; 16/1 = %.2f   "
        "target >= 0.5: %s%s\n",
        rate[0].per_second, rate[1].per_second, rate[2].per_second, rate_ratio,
        Verdict(rate_ratio >= 0.5),
        rate[0].all_delivered && rate[1].all_delivered && rate[2].all_delivered
            ? ""
            : "  (a watcher missed deltas!)");
  }
  if (stall_only) return 0;
  std::printf(
      "  upload (wire) %.0f MB/s, download %.0f MB/s (%.1f MB PLY, medians)  target >= 200: "
      "%s / %s\n",
      transfer.upload_wire_mb_s, transfer.download_mb_s, transfer.megabytes,
      Verdict(transfer.upload_wire_mb_s >= 200), Verdict(transfer.download_mb_s >= 200));
  std::printf(
      "  upload incl. parse + session creation %.0f MB/s (no target; session creation "
      "%.0f ms of it in-process, %.0f ms of that EstimateCellSize)\n",
      transfer.upload_mb_s, transfer.create_ms, transfer.cell_estimate_ms);
  std::printf(
      "  download process CPU %.0f ms; watch snapshot (%.1f MB of chunks) slot order %.0f "
      "MB/s (CPU %.0f ms), id order %.0f MB/s (CPU %.0f ms), medians\n",
      transfer.download_cpu_ms, transfer.watch_megabytes, transfer.watch_slot_mb_s,
      transfer.watch_slot_cpu_ms, transfer.watch_id_mb_s, transfer.watch_id_cpu_ms);
  return 0;
}

}  // namespace
}  // namespace scanclean

int main(int argc, char** argv) { return scanclean::Main(argc, argv); }
