#include "client/cli/embedded_backend.h"

#include <chrono>
#include <filesystem>
#include <system_error>
#include <utility>

#include "absl/strings/str_cat.h"
#include "client/cli/scored_points.h"
#include "server/core/io/point_file.h"
#include "server/session/outlier_cache.h"
#include "server/session/session_manager.h"
#include "server/tools/outliers/outliers.h"

namespace scanclean::cli {
namespace {

class Stopwatch {
 public:
  double ms() const {
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start_)
        .count();
  }

 private:
  std::chrono::steady_clock::time_point start_ = std::chrono::steady_clock::now();
};

EditResult ToEditResult(const Session& session, std::string tool, const ApplyResult& r, double ms) {
  EditResult out;
  out.session = session.id();
  out.tool = std::move(tool);
  out.version = r.version;
  out.removed = r.removed;
  out.changed = r.changed;
  out.added = r.added;
  out.points = r.points;
  out.ms = ms;
  out.stats = r.stats;
  return out;
}

absl::StatusOr<std::unique_ptr<SessionManager>> OpenManager(const std::string& data_dir) {
  SessionManager::Options options;
  options.data_dir = data_dir;
  return SessionManager::Open(options);
}

class EmbeddedBackend : public Backend {
 public:
  // `manager` over the store in `data_dir`; or, while that directory does not exist, an empty
  // in-memory one, replaced by the store (and the directory created) on the first import.
  EmbeddedBackend(std::unique_ptr<SessionManager> manager, std::string data_dir, bool have_store)
      : manager_(std::move(manager)), data_dir_(std::move(data_dir)), have_store_(have_store) {}

  absl::StatusOr<ImportResult> Import(const std::string& file, const std::string& name,
                                      const Interrupter* interrupter) override {
    const Stopwatch watch;
    ReadReport report;
    absl::StatusOr<PointSet> points = ReadPointFile(file, {}, &report, interrupter);
    if (!points.ok()) return points.status();
    if (absl::Status s = OpenStore(); !s.ok()) return s;
    std::string chosen = name;
    if (chosen.empty()) {
      const std::string stem = std::filesystem::path(file).stem().string();
      chosen = stem.empty() ? "scan" : stem;
      for (int suffix = 2; NameTaken(chosen); ++suffix) chosen = absl::StrCat(stem, "-", suffix);
    }
    absl::StatusOr<std::shared_ptr<Session>> session = manager_->Create(chosen, *std::move(points));
    if (!session.ok()) return session.status();
    ImportResult out;
    out.session = (*session)->id();
    out.name = (*session)->name();
    const SessionSummary summary = (*session)->Summary();
    out.points = summary.points;
    out.version = summary.version;
    out.dropped_invalid = report.dropped_invalid;
    out.format = report.format_detail;
    out.warnings = report.warnings;
    out.ms = watch.ms();
    return out;
  }

  absl::StatusOr<ExportResult> Export(const std::string& session_name, const std::string& file,
                                      bool ascii, const Interrupter* interrupter) override {
    const Stopwatch watch;
    if (absl::Status s = CheckOutputPath(file); !s.ok()) return s;
    absl::StatusOr<std::shared_ptr<Session>> session = manager_->Get(session_name);
    if (!session.ok()) return session.status();
    auto [points, version] = (*session)->Snapshot();
    WriteOptions options;
    options.binary = !ascii;
    ExportResult out;
    if (absl::Status s = WritePointFile(points, file, options, interrupter, &out.report); !s.ok()) {
      return s;
    }
    out.session = (*session)->id();
    out.file = file;
    out.version = version;
    out.points = points.size();
    std::error_code ec;
    out.bytes = std::filesystem::file_size(file, ec);
    out.ms = watch.ms();
    return out;
  }

  absl::StatusOr<std::vector<SessionEntry>> ListSessions() override {
    std::vector<SessionEntry> out;
    for (const SessionSummary& s : manager_->List()) {
      out.push_back({s.id, s.name, s.points, s.version, s.damage});
    }
    return out;
  }

  absl::Status DeleteSession(const std::string& session) override {
    return manager_->Delete(session);
  }

  absl::StatusOr<BackupResult> Backup(const std::string& dir) override {
    const Stopwatch watch;
    std::vector<DamagedSession> skipped;
    if (absl::Status s = manager_->Backup(dir, &skipped); !s.ok()) return s;
    BackupResult out;
    out.dir = dir;
    std::error_code ec;
    for (const auto& file : std::filesystem::recursive_directory_iterator(dir, ec)) {
      if (!file.is_regular_file()) continue;
      ++out.files;
      out.bytes += file.file_size();
    }
    for (const DamagedSession& d : skipped) out.skipped.push_back(d.id + ": " + d.reason);
    out.ms = watch.ms();
    return out;
  }

  absl::StatusOr<InfoResult> Info(const std::string& session_name) override {
    const Stopwatch watch;
    absl::StatusOr<std::shared_ptr<Session>> session = manager_->Get(session_name);
    if (!session.ok()) return session.status();
    const SessionSummary s = (*session)->Summary();
    InfoResult out;
    out.id = s.id;
    out.name = s.name;
    out.points = s.points;
    out.version = s.version;
    out.bounds = s.world_bounds;
    out.attributes = s.attributes;
    out.has_normals = s.has_normals;
    out.has_colors = s.has_colors;
    out.has_radii = s.has_radii;
    out.undo_depth = s.undo_depth;
    out.redo_depth = s.redo_depth;
    out.selected = (*session)->GetSelection(kCliClient).size();
    out.ms = watch.ms();
    return out;
  }

  absl::StatusOr<EditResult> ApplyTool(const std::string& session_name, const ToolRequest& request,
                                       const Interrupter* interrupter) override {
    const Stopwatch watch;
    absl::StatusOr<std::shared_ptr<Session>> session = manager_->Get(session_name);
    if (!session.ok()) return session.status();
    Session& target = **session;
    absl::StatusOr<ApplyResult> r =
        target.ApplyTool(request.tool, kCliClient, [&](const SessionView& view) {
          return RunToolWithCache(request, view, target.outlier_cache(), kCliClient, interrupter);
        });
    if (!r.ok()) return r.status();
    return ToEditResult(**session, request.tool, *r, watch.ms());
  }

  absl::StatusOr<SelectResult> Select(const std::string& session_name,
                                      const SelectRequest& request) override {
    const Stopwatch watch;
    absl::StatusOr<std::shared_ptr<Session>> session = manager_->Get(session_name);
    if (!session.ok()) return session.status();
    SelectResult out;
    out.session = (*session)->id();
    out.version = (*session)->version();
    switch (request.op) {
      case SelectRequest::Op::kAdd:
      case SelectRequest::Op::kSubtract: {
        absl::StatusOr<std::size_t> n = (*session)->SelectBrush(
            kCliClient, request.brush,
            request.op == SelectRequest::Op::kAdd ? SelectOp::kAdd : SelectOp::kSubtract);
        if (!n.ok()) return n.status();
        out.selected = *n;
        break;
      }
      case SelectRequest::Op::kClear:
        out.selected = (*session)->ClearSelection(kCliClient);
        break;
      case SelectRequest::Op::kInvert:
        out.selected = (*session)->InvertSelection(kCliClient);
        break;
    }
    out.ms = watch.ms();
    return out;
  }

  absl::StatusOr<EditResult> Undo(const std::string& session_name) override {
    return UndoRedo(session_name, /*undo=*/true);
  }
  absl::StatusOr<EditResult> Redo(const std::string& session_name) override {
    return UndoRedo(session_name, /*undo=*/false);
  }

  absl::StatusOr<ClassifyResult> Classify(const std::string& session_name,
                                          const ToolRequest& request, bool with_points,
                                          const Interrupter* interrupter) override {
    const Stopwatch watch;
    absl::StatusOr<std::shared_ptr<Session>> session = manager_->Get(session_name);
    if (!session.ok()) return session.status();
    absl::StatusOr<OutlierOptions> options = ParseOutlierOptions(request.params);
    if (!options.ok()) return options.status();
    ClassifyResult out;
    out.session = (*session)->id();
    absl::Status status;
    Session& target = **session;
    target.ReadAt(kCliClient, [&](const SessionView& view, std::uint64_t version) {
      absl::StatusOr<CachedOutlierScores> scores = ClassifyOutliersCached(
          target.outlier_cache(), view, kCliClient, request.scope, *options, interrupter);
      if (!scores.ok()) {
        status = scores.status();
        return;
      }
      const OutlierScores& s = *scores->scores;
      const std::vector<float> combined = CombineScores(s, options->combination);
      out.version = version;
      out.points = s.size();
      out.would_remove = SelectOutliers(s, combined, *options).size();
      out.cached = scores->cached;
      out.stats = OutlierStats(s, *options);
      if (!with_points) return;
      absl::StatusOr<PointSet> scored = ScoredPoints(
          view.points, s.slots, {s.plane, s.miniball, s.reciprocity, s.statistical, combined});
      if (!scored.ok()) {
        status = scored.status();
        return;
      }
      out.scored = *std::move(scored);
    });
    if (!status.ok()) return status;
    out.ms = watch.ms();
    return out;
  }

  absl::StatusOr<FetchResult> Fetch(const std::string& session_name) override {
    const Stopwatch watch;
    absl::StatusOr<std::shared_ptr<Session>> session = manager_->Get(session_name);
    if (!session.ok()) return session.status();
    FetchResult out;
    out.session = (*session)->id();
    auto [points, version] = (*session)->Snapshot();
    out.points = std::move(points);
    out.version = version;
    const Selection selection = (*session)->GetSelection(kCliClient);
    out.selection.assign(selection.ids().begin(), selection.ids().end());
    out.ms = watch.ms();
    return out;
  }

 private:
  absl::Status OpenStore() {
    if (have_store_) return absl::OkStatus();
    std::error_code ec;
    std::filesystem::create_directories(data_dir_, ec);
    if (ec) {
      return absl::FailedPreconditionError(
          absl::StrCat("data dir '", data_dir_, "': cannot create it: ", ec.message()));
    }
    absl::StatusOr<std::unique_ptr<SessionManager>> manager = OpenManager(data_dir_);
    if (!manager.ok()) return manager.status();
    manager_ = *std::move(manager);
    have_store_ = true;
    return absl::OkStatus();
  }

  bool NameTaken(const std::string& name) const {
    for (const SessionSummary& s : manager_->List()) {
      if (s.name == name) return true;
    }
    return false;
  }

  absl::StatusOr<EditResult> UndoRedo(const std::string& session_name, bool undo) {
    const Stopwatch watch;
    absl::StatusOr<std::shared_ptr<Session>> session = manager_->Get(session_name);
    if (!session.ok()) return session.status();
    absl::StatusOr<ApplyResult> r =
        undo ? (*session)->Undo(kCliClient) : (*session)->Redo(kCliClient);
    if (!r.ok()) return r.status();
    return ToEditResult(**session, undo ? "undo" : "redo", *r, watch.ms());
  }

  std::unique_ptr<SessionManager> manager_;
  std::string data_dir_;
  bool have_store_;
};

}  // namespace

absl::StatusOr<std::unique_ptr<Backend>> OpenEmbeddedBackend(const std::string& data_dir) {
  std::error_code ec;
  // Commands that only read (sessions, info, export, ...) leave a missing data dir missing.
  const bool exists = data_dir.empty() || std::filesystem::exists(data_dir, ec);
  if (exists && !data_dir.empty() && !std::filesystem::is_directory(data_dir, ec)) {
    return absl::FailedPreconditionError(
        absl::StrCat("data dir '", data_dir, "' is not a directory"));
  }
  absl::StatusOr<std::unique_ptr<SessionManager>> manager = OpenManager(exists ? data_dir : "");
  if (!manager.ok()) return manager.status();
  return std::unique_ptr<Backend>(
      new EmbeddedBackend(*std::move(manager), data_dir, /*have_store=*/exists));
}

}  // namespace scanclean::cli
