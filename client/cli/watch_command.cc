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
#include "client/cli/remote_backend.h"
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

namespace {

// The state of one watch: the replica, the version held, and what each event prints.
class Follower {
 public:
  Follower(const WatchArgs& args, const Printer& printer)
      : args_(args), printer_(printer), held_(args.from_version), holds_(args.from_version > 0) {}

  // Applies one event and prints its line; an error ends the watch.
  absl::Status OnEvent(const v1::WatchEvent& event) {
    nlohmann::json line;
    std::string human;
    absl::Status status;
    switch (event.event_case()) {
      case v1::WatchEvent::kSnapshotBegin: {
        snapshot_started_ = true;
        status = replica_.Apply(event);
        const v1::SnapshotBegin& b = event.snapshot_begin();
        line = {{"event", "snapshot_begin"}, {"version", b.version()}, {"points", b.point_count()}};
        human =
            absl::StrFormat("snapshot of %d points at version %d", b.point_count(), b.version());
        break;
      }
      case v1::WatchEvent::kSnapshotPoints:
        status = replica_.Apply(event);
        break;
      case v1::WatchEvent::kSnapshotEnd:
        status = replica_.Apply(event);
        if (status.ok()) {
          held_ = replica_.version();
          holds_ = true;
          line = {{"event", "snapshot_end"},
                  {"version", replica_.version()},
                  {"points", replica_.points().size()}};
          human = absl::StrFormat("snapshot complete: %d points at version %d",
                                  replica_.points().size(), replica_.version());
        }
        break;
      case v1::WatchEvent::kDelta:
        status = OnDelta(event, &line, &human);
        break;
      case v1::WatchEvent::kResync:
        status = replica_.Apply(event);
        holds_ = false;
        snapshot_started_ = false;
        line = {{"event", "resync"},
                {"version", event.resync().version()},
                {"reason", event.resync().reason()}};
        human = absl::StrCat("resync after version ", event.resync().version(), ": ",
                             event.resync().reason());
        break;
      case v1::WatchEvent::kProgress:
        OnProgress(event.progress(), &line, &human);
        break;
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
    if (status.ok() && !line.is_null()) printer_.Result(line, human);
    return status;
  }

  // True once the version asked for with --until-version is held.
  bool Done() const {
    return args_.until_version.has_value() && holds_ && held_ >= *args_.until_version &&
           (replica_.ready() || args_.from_version > 0);
  }

  // Prints the `end` line after writing --out (also after a failed stream, as long as the
  // replica is complete). Returns `failure` or the write's error.
  absl::Status End(absl::Status failure, const std::string& reason, double ms) {
    nlohmann::json end = {{"event", "end"}, {"reason", failure.ok() ? reason : "error"}};
    if (holds_) end["version"] = held_;
    if (replica_.ready()) end["points"] = replica_.points().size();
    std::string human = absl::StrCat("watch ended (", failure.ok() ? reason : "error", ")");
    if (!args_.out.empty()) {
      absl::Status written = WriteOut(&end, &human);
      if (failure.ok()) failure = written;
    }
    if (!failure.ok()) return failure;
    end["ms"] = RoundMs(ms);
    printer_.Result(end, human);
    return absl::OkStatus();
  }

 private:
  absl::Status OnDelta(const v1::WatchEvent& event, nlohmann::json* line, std::string* human) {
    const v1::DeltaEvent& d = event.delta();
    if (replica_.ready()) {
      if (absl::Status s = replica_.Apply(event); !s.ok()) return s;
    } else if (snapshot_started_ || !holds_) {
      return absl::DataLossError(
          absl::StrCat("delta ", d.version(), " before a complete snapshot"));
    } else if (d.version() != held_ + 1) {
      return absl::DataLossError(
          absl::StrCat("delta ", d.version(), " does not follow version ", held_));
    }
    held_ = d.version();
    *line = {{"event", "delta"},
             {"version", d.version()},
             {"removed", d.removed().count()},
             {"changed", d.changed().count()},
             {"added", d.added().count()}};
    *human = absl::StrFormat("version %d: removed %d, changed %d, added %d", d.version(),
                             d.removed().count(), d.changed().count(), d.added().count());
    if (replica_.ready()) {
      (*line)["points"] = replica_.points().size();
      absl::StrAppend(human, absl::StrFormat(" (%d points)", replica_.points().size()));
    }
    return absl::OkStatus();
  }

  void OnProgress(const v1::ProgressEvent& p, nlohmann::json* line, std::string* human) {
    // People get one line per stage; --json gets every event.
    const std::string stage = absl::StrCat(p.request_id(), " ", p.tool(), " ", p.stage());
    if (printer_.json() || stage != last_stage_) {
      *line = {{"event", "progress"},
               {"request_id", p.request_id()},
               {"tool", p.tool()},
               {"stage", p.stage()},
               {"fraction", p.fraction()}};
      *human = absl::StrFormat("%s: %s ...", p.tool(), p.stage());
    }
    last_stage_ = stage;
  }

  absl::Status WriteOut(nlohmann::json* end, std::string* human) {
    if (!replica_.ready()) {
      return absl::FailedPreconditionError("no complete snapshot to write to --out");
    }
    WriteOptions options;
    options.binary = !args_.ascii;
    WriteReport written;
    if (absl::Status s = WritePointFile(replica_.points(), args_.out, options, nullptr, &written);
        !s.ok()) {
      return s;
    }
    std::error_code ec;
    (*end)["file"] = args_.out;
    (*end)["bytes"] = std::filesystem::file_size(args_.out, ec);
    AddWriteReport(written, end);
    for (const std::string& warning : WriteWarnings(args_.out, written)) printer_.Warning(warning);
    absl::StrAppend(
        human, absl::StrFormat(": wrote %d points at version %d to %s", replica_.points().size(),
                               replica_.version(), args_.out));
    return absl::OkStatus();
  }

  const WatchArgs& args_;
  const Printer& printer_;
  client::Replica replica_;
  // The version this watcher holds: the replica's, or with --from-version and no snapshot yet
  // the last delta's.
  std::uint64_t held_;
  bool holds_;
  bool snapshot_started_ = false;
  std::string last_stage_;
};

}  // namespace

absl::Status RunWatch(const std::string& target, const RemoteOptions& remote, const WatchArgs& args,
                      const Printer& printer) {
  const auto start = std::chrono::steady_clock::now();
  if (!args.out.empty()) {
    if (args.from_version > 0) {
      return absl::InvalidArgumentError(
          "--out needs the replica's snapshot: watch from version 0 (without --from-version)");
    }
    if (absl::Status s = CheckOutputPath(args.out); !s.ok()) return s;
  }

  grpc::ClientContext context;
  const SignalCanceller signals(&context);  // before any gRPC thread exists
  absl::StatusOr<std::shared_ptr<grpc::Channel>> connected =
      client::Connect(target, ToConnectOptions(remote));
  if (!connected.ok()) return connected.status();
  std::shared_ptr<grpc::Channel> channel = *std::move(connected);
  WaitForStartingServer(*channel);
  std::unique_ptr<v1::ScanClean::Stub> stub = v1::ScanClean::NewStub(channel);
  v1::WatchRequest request;
  request.set_session(args.session);
  request.set_from_version(args.from_version);
  // A file keeps the session's id (import) order; a watcher without one takes the faster
  // slot-order snapshot.
  request.set_id_order(!args.out.empty());
  std::unique_ptr<grpc::ClientReader<v1::WatchEvent>> reader = stub->Watch(&context, request);

  Follower follower(args, printer);
  std::string reason = "stream_end";
  absl::Status failure;
  v1::WatchEvent event;
  while (reader->Read(&event)) {
    failure = follower.OnEvent(event);
    if (!failure.ok()) break;
    if (follower.Done()) {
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
  return follower.End(failure, reason, MsSince(start));
}

}  // namespace scanclean::cli
