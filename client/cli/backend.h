// Backend: what the `scanclean` commands ask of a scan-cleaning engine, independent of where
// it runs. The embedded backend drives a SessionManager in this process; a remote backend
// would speak the wire API. Commands format the result structs (output.h), so both modes
// print the same lines.
#ifndef SCANCLEAN_CLIENT_CLI_BACKEND_H_
#define SCANCLEAN_CLIENT_CLI_BACKEND_H_

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/brush.h"
#include "server/core/interrupter.h"
#include "server/core/io/point_file.h"
#include "server/core/point_set.h"
#include "server/tools/registry.h"

namespace scanclean::cli {

// The client name under which the command line keeps its selection in a session.
inline constexpr char kCliClient[] = "cli";

struct ImportResult {
  std::string session;  // id
  std::string name;
  std::size_t points = 0;
  std::uint64_t version = 0;
  std::uint64_t dropped_invalid = 0;
  std::string format;                 // reader's detail, e.g. "ply ascii"
  std::vector<std::string> warnings;  // the reader's (ReadReport::warnings)
  double ms = 0.0;
};

struct ExportResult {
  std::string session;
  std::string file;
  std::size_t points = 0;
  std::uint64_t version = 0;  // the session version written
  std::uint64_t bytes = 0;
  WriteReport report;  // format detail, LAS scale and offset
  double ms = 0.0;
};

struct SessionEntry {
  std::string id;
  std::string name;
  std::size_t points = 0;
  std::uint64_t version = 0;
  std::string damage;  // set for a session the store cannot serve
};

// A copy of the store (`scanclean backup`).
struct BackupResult {
  std::string dir;
  std::size_t files = 0;
  std::uint64_t bytes = 0;
  std::vector<std::string> skipped;  // damaged sessions left out: "id: reason"
  double ms = 0.0;
};

struct InfoResult {
  std::string id;
  std::string name;
  std::size_t points = 0;
  std::uint64_t version = 0;
  Eigen::AlignedBox3d bounds;  // world
  std::vector<AttributeSpec> attributes;
  bool has_normals = false;
  bool has_colors = false;
  bool has_radii = false;
  std::size_t undo_depth = 0;
  std::size_t redo_depth = 0;
  std::size_t selected = 0;
  double ms = 0.0;
};

// A committed edit: a tool, an undo or a redo.
struct EditResult {
  std::string session;
  std::string tool;  // "erase", "normals", ..., "undo", "redo"
  std::uint64_t version = 0;
  std::size_t removed = 0;
  std::size_t changed = 0;
  std::size_t added = 0;
  std::size_t points = 0;
  double ms = 0.0;
  std::map<std::string, double> stats;  // the tool's counters (Edit::stats), if any
};

struct SelectRequest {
  enum class Op { kAdd, kSubtract, kClear, kInvert };
  Op op = Op::kAdd;
  Brush brush;  // kAdd, kSubtract
};

struct SelectResult {
  std::string session;
  std::uint64_t version = 0;  // the session version the selection was made at
  std::size_t selected = 0;
  double ms = 0.0;
};

// The points of a session as of one version, with the command line's selection.
struct FetchResult {
  std::string session;
  PointSet points;
  std::uint64_t version = 0;
  std::vector<PointId> selection;
  double ms = 0.0;
};

// An outlier classification for a preview (paper §5.3.4); nothing is removed.
struct ClassifyResult {
  std::string session;
  std::uint64_t version = 0;     // the session version the scores belong to
  std::size_t points = 0;        // scope points scored
  std::size_t would_remove = 0;  // points the cut (threshold or percent) selects
  bool cached = false;           // the session's cached scores were reused
  double ms = 0.0;
  std::string file;  // where the scored points were written, if anywhere
  WriteReport file_report;
  std::map<std::string, double> stats;  // what the classification chose (the tool's stats)
  // With `with_points`: the scope's points with every column of the session plus the float
  // attributes outlier_plane, outlier_miniball, outlier_reciprocity, outlier_statistical and
  // outlier_score (the combined score).
  PointSet scored;
};

class Backend {
 public:
  virtual ~Backend() = default;

  // `name` empty: the file's stem, made unique with a suffix when taken.
  virtual absl::StatusOr<ImportResult> Import(const std::string& file, const std::string& name,
                                              const Interrupter* interrupter) = 0;
  virtual absl::StatusOr<ExportResult> Export(const std::string& session, const std::string& file,
                                              bool ascii, const Interrupter* interrupter) = 0;
  virtual absl::StatusOr<std::vector<SessionEntry>> ListSessions() = 0;
  virtual absl::Status DeleteSession(const std::string& session) = 0;
  // A consistent copy of the whole store written into `dir` (created; empty or absent), a
  // data directory of its own.
  virtual absl::StatusOr<BackupResult> Backup(const std::string& dir) = 0;
  virtual absl::StatusOr<InfoResult> Info(const std::string& session) = 0;
  // Runs a registry tool on the session and commits its edit.
  virtual absl::StatusOr<EditResult> ApplyTool(const std::string& session,
                                               const ToolRequest& request,
                                               const Interrupter* interrupter) = 0;
  virtual absl::StatusOr<SelectResult> Select(const std::string& session,
                                              const SelectRequest& request) = 0;
  virtual absl::StatusOr<EditResult> Undo(const std::string& session) = 0;
  virtual absl::StatusOr<EditResult> Redo(const std::string& session) = 0;
  virtual absl::StatusOr<FetchResult> Fetch(const std::string& session) = 0;
  // Scores the scope of an `outliers` request without removing anything.
  virtual absl::StatusOr<ClassifyResult> Classify(const std::string& session,
                                                  const ToolRequest& request, bool with_points,
                                                  const Interrupter* interrupter) = 0;
};

}  // namespace scanclean::cli

#endif  // SCANCLEAN_CLIENT_CLI_BACKEND_H_
