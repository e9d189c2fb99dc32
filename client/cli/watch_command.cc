#include "client/cli/watch_command.h"

#include <grpcpp/grpcpp.h>
#include <pthread.h>
#include <signal.h>
#include <time.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <system_error>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/lib/replica.h"
#include "client/lib/session_handle.h"
#include "scanclean/v1/scanclean.grpc.pb.h"
#include "server/core/io/point_file.h"

namespace scanclean::cli {
namespace {

namespace v1 = ::scanclean::v1;

// Turns SIGINT/SIGTERM into a cancellation of one call. The signals are blocked in this
// thread (and so in every thread gRPC starts afterwards) and taken by a thread of our own,
// which may call TryCancel, unlike a signal handler.
class SignalCanceller {
 public:
  explicit SignalCanceller(grpc::ClientContext* context) : context_(context) {
    sigemptyset(&signals_);
    sigaddset(&signals_, SIGINT);
    sigaddset(&signals_, SIGTERM);
    pthread_sigmask(SIG_BLOCK, &signals_, &previous_);
    thread_ = std::thread([this] {
      const timespec tick{0, 100 * 1000 * 1000};
      while (!done_.load()) {
        if (sigtimedwait(&signals_, nullptr, &tick) > 0) {
          signalled_.store(true);
          context_->TryCancel();
          return;
        }
      }
    });
  }
  ~SignalCanceller() {
    done_.store(true);
    if (thread_.joinable()) thread_.join();
    pthread_sigmask(SIG_SETMASK, &previous_, nullptr);
  }
  SignalCanceller(const SignalCanceller&) = delete;
  SignalCanceller& operator=(const SignalCanceller&) = delete;

  bool signalled() const { return signalled_.load(); }

 private:
  grpc::ClientContext* context_;
  sigset_t signals_;
  sigset_t previous_;
  std::atomic<bool> done_{false};
  std::atomic<bool> signalled_{false};
  std::thread thread_;
};

double MsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start)
      .count();
}

}  // namespace

absl::Status RunWatch(const std::string& target, const WatchArgs& args, const Printer& printer) {
  const auto start = std::chrono::steady_clock::now();
  if (!args.out.empty()) {
    if (args.from_version > 0) {
      return absl::InvalidArgumentError(
          "--out needs the replica's snapshot: watch from version 0 (without --from-version)");
    }
    if (FormatFromPath(args.out) == PointFormat::kUnknown) {
      return absl::InvalidArgumentError(absl::StrCat(args.out, ": unknown file extension"));
    }
  }

  grpc::ClientContext context;
  const SignalCanceller signals(&context);  // before any gRPC thread exists
  std::shared_ptr<grpc::Channel> channel = client::Connect(target);
  std::unique_ptr<v1::ScanClean::Stub> stub = v1::ScanClean::NewStub(channel);
  v1::WatchRequest request;
  request.set_session(args.session);
  request.set_from_version(args.from_version);
  // A file keeps the session's id (import) order; a watcher without one takes the faster
  // slot-order snapshot.
  request.set_id_order(!args.out.empty());
  std::unique_ptr<grpc::ClientReader<v1::WatchEvent>> reader = stub->Watch(&context, request);

  client::Replica replica;
  // The version this watcher holds: the replica's, or with --from-version and no snapshot yet
  // the last delta's.
  std::uint64_t held = args.from_version;
  bool holds = args.from_version > 0;
  bool snapshot_started = false;
  std::string reason = "stream_end";
  std::string last_stage;
  absl::Status failure;
  v1::WatchEvent event;
  while (reader->Read(&event)) {
    nlohmann::json line;
    std::string human;
    switch (event.event_case()) {
      case v1::WatchEvent::kSnapshotBegin: {
        snapshot_started = true;
        failure = replica.Apply(event);
        const v1::SnapshotBegin& b = event.snapshot_begin();
        line = {{"event", "snapshot_begin"}, {"version", b.version()}, {"points", b.point_count()}};
        human =
            absl::StrFormat("snapshot of %d points at version %d", b.point_count(), b.version());
        break;
      }
      case v1::WatchEvent::kSnapshotPoints:
        failure = replica.Apply(event);
        break;
      case v1::WatchEvent::kSnapshotEnd:
        failure = replica.Apply(event);
        if (failure.ok()) {
          held = replica.version();
          holds = true;
          line = {{"event", "snapshot_end"},
                  {"version", replica.version()},
                  {"points", replica.points().size()}};
          human = absl::StrFormat("snapshot complete: %d points at version %d",
                                  replica.points().size(), replica.version());
        }
        break;
      case v1::WatchEvent::kDelta: {
        const v1::DeltaEvent& d = event.delta();
        if (replica.ready()) {
          failure = replica.Apply(event);
        } else if (snapshot_started || !holds) {
          failure = absl::DataLossError(
              absl::StrCat("delta ", d.version(), " before a complete snapshot"));
        } else if (d.version() != held + 1) {
          failure = absl::DataLossError(
              absl::StrCat("delta ", d.version(), " does not follow version ", held));
        }
        if (failure.ok()) {
          held = d.version();
          line = {{"event", "delta"},
                  {"version", d.version()},
                  {"removed", d.removed().count()},
                  {"changed", d.changed().count()},
                  {"added", d.added().count()}};
          if (replica.ready()) line["points"] = replica.points().size();
          human = absl::StrFormat("version %d: removed %d, changed %d, added %d", d.version(),
                                  d.removed().count(), d.changed().count(), d.added().count());
          if (replica.ready())
            absl::StrAppend(&human, absl::StrFormat(" (%d points)", replica.points().size()));
        }
        break;
      }
      case v1::WatchEvent::kResync:
        failure = replica.Apply(event);
        holds = false;
        snapshot_started = false;
        line = {{"event", "resync"},
                {"version", event.resync().version()},
                {"reason", event.resync().reason()}};
        human = absl::StrCat("resync after version ", event.resync().version(), ": ",
                             event.resync().reason());
        break;
      case v1::WatchEvent::kProgress: {
        const v1::ProgressEvent& p = event.progress();
        line = {{"event", "progress"},
                {"request_id", p.request_id()},
                {"tool", p.tool()},
                {"stage", p.stage()},
                {"fraction", p.fraction()}};
        // People get one line per stage; --json gets every event.
        const std::string stage = absl::StrCat(p.request_id(), " ", p.tool(), " ", p.stage());
        if (printer.json() || stage != last_stage) {
          human = absl::StrFormat("%s: %s ...", p.tool(), p.stage());
        } else {
          line = nullptr;
        }
        last_stage = stage;
        break;
      }
      case v1::WatchEvent::kPresence: {
        nlohmann::json clients = nlohmann::json::array();
        for (const v1::ClientPresence& c : event.presence().clients()) {
          clients.push_back({{"client", c.client()}, {"label", c.label()}});
        }
        line = {{"event", "presence"}, {"clients", clients}};
        human = absl::StrFormat("%d clients present", event.presence().clients_size());
        break;
      }
      case v1::WatchEvent::EVENT_NOT_SET:
        break;
    }
    if (!failure.ok()) break;
    if (!line.is_null()) printer.Result(line, human);
    if (args.until_version.has_value() && holds && held >= *args.until_version &&
        (replica.ready() || args.from_version > 0)) {
      reason = "until_version";
      break;
    }
  }
  if (!failure.ok() || reason == "until_version") context.TryCancel();
  const grpc::Status final_status = reader->Finish();
  if (signals.signalled()) reason = "interrupted";
  if (failure.ok() && reason == "stream_end" && !final_status.ok()) {
    failure = client::FromGrpcStatus(final_status);
  }

  // The replica is written even when the stream failed, as long as it is complete.
  nlohmann::json end = {{"event", "end"}, {"reason", failure.ok() ? reason : "error"}};
  if (holds) end["version"] = held;
  if (replica.ready()) end["points"] = replica.points().size();
  std::string human = absl::StrCat("watch ended (", failure.ok() ? reason : "error", ")");
  if (!args.out.empty()) {
    if (!replica.ready()) {
      if (failure.ok())
        failure = absl::FailedPreconditionError("no complete snapshot to write to --out");
    } else {
      WriteOptions options;
      options.binary = !args.ascii;
      if (absl::Status s = WritePointFile(replica.points(), args.out, options); !s.ok()) {
        if (failure.ok()) failure = s;
      } else {
        std::error_code ec;
        end["file"] = args.out;
        end["bytes"] = std::filesystem::file_size(args.out, ec);
        absl::StrAppend(&human,
                        absl::StrFormat(": wrote %d points at version %d to %s",
                                        replica.points().size(), replica.version(), args.out));
      }
    }
  }
  if (!failure.ok()) return failure;
  end["ms"] = RoundMs(MsSince(start));
  printer.Result(end, human);
  return absl::OkStatus();
}

}  // namespace scanclean::cli
