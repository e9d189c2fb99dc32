// SessionStore::Load: decoding the snapshot columns and replaying the journal.
#include <sqlite3.h>

#include <cstring>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"
#include "server/session/delta_codec.h"
#include "server/session/session_store.h"
#include "server/session/sqlite_db.h"
#include "server/session/store_format.h"

namespace scanclean {

using store::Damaged;

namespace {

SessionSummary SummaryOfPoints(const SessionSummary& base, const PointSet& points) {
  SessionSummary s = base;
  s.has_normals = points.has_normals();
  s.has_colors = points.has_colors();
  s.has_radii = points.has_radii();
  s.attributes = points.attributes();
  return s;
}

}  // namespace

absl::StatusOr<RecoveredSession> SessionStore::LoadLocked(RecoveredSession out,
                                                          std::int64_t snapshot_version,
                                                          const ReadColumn& read_column) {
  const std::string& sid = id_;
  std::string bytes;
  if (auto s = read_column("meta", &bytes); !s.ok()) return s;
  store::SnapshotMeta meta;
  if (!store::DecodeSnapshotMeta(bytes, &meta)) {
    return Damaged(sid, "the snapshot meta row is malformed");
  }
  const SessionSummary& schema = meta.schema;
  const std::uint64_t count = meta.count;
  PointSet& points = out.points;
  points.set_origin(meta.origin);
  points.metadata() = meta.metadata;
  if (schema.has_normals) points.EnableNormals();
  if (schema.has_colors) points.EnableColors();
  if (schema.has_radii) points.EnableRadii();
  for (const AttributeSpec& spec : schema.attributes) {
    if (auto s = points.AddAttribute(spec); !s.ok()) return Damaged(sid, std::string(s.message()));
  }

  // Decodes a column of fixed-size values and hands each to `set(i, value)`.
  auto load = [&](std::string_view name, auto sample, auto&& set) -> absl::Status {
    using T = decltype(sample);
    if (auto s = read_column(name, &bytes); !s.ok()) return s;
    if (bytes.size() != count * sizeof(T)) {
      return Damaged(sid, absl::StrCat("snapshot column '", AbslView(name), "' holds ",
                                       bytes.size(), " bytes for ", count, " points"));
    }
    for (std::size_t i = 0; i < count; ++i) {
      T value;
      std::memcpy(static_cast<void*>(&value), bytes.data() + i * sizeof(T), sizeof(T));
      set(i, value);
    }
    return absl::OkStatus();
  };
  std::vector<PointId> ids;
  ids.reserve(count);
  if (auto s = load("ids", PointId{}, [&](std::size_t, PointId v) { ids.push_back(v); }); !s.ok()) {
    return s;
  }
  points.Reserve(count);
  bool ids_ok = true;
  if (auto s = load("positions", Eigen::Vector3f{},
                    [&](std::size_t i, const Eigen::Vector3f& p) {
                      ids_ok = ids_ok && points.Restore(ids[i], p) != kNoSlot;
                    });
      !s.ok()) {
    return s;
  }
  if (!ids_ok) return Damaged(sid, "the snapshot repeats a point id");
  // Fresh slots 0..count-1 in snapshot order.
  if (schema.has_normals) {
    auto column = points.mutable_normals();
    if (auto s = load("normals", Eigen::Vector3f{},
                      [&](std::size_t i, const Eigen::Vector3f& v) { column[i] = v; });
        !s.ok()) {
      return s;
    }
  }
  if (schema.has_colors) {
    auto column = points.mutable_colors();
    if (auto s = load("colors", Rgba{}, [&](std::size_t i, Rgba v) { column[i] = v; }); !s.ok()) {
      return s;
    }
  }
  if (schema.has_radii) {
    auto column = points.mutable_radii();
    if (auto s = load("radii", 0.0f, [&](std::size_t i, float v) { column[i] = v; }); !s.ok()) {
      return s;
    }
  }
  for (std::size_t a = 0; a < schema.attributes.size(); ++a) {
    auto column = points.mutable_attribute(static_cast<int>(a));
    if (auto s =
            load(absl::StrCat("attr.", a), 0.0, [&](std::size_t i, double v) { column[i] = v; });
        !s.ok()) {
      return s;
    }
  }
  // Ids issued beyond the live ones (points added, then removed) are never handed out again.
  points.AdvanceNextId(meta.next_id);

  // Replay the journal above the snapshot; collect the history stacks.
  {
    auto stmt = db_->Prepare("SELECT version, stack, data, checksum FROM journal ORDER BY version");
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    std::uint64_t version = static_cast<std::uint64_t>(snapshot_version);
    int rc;
    while ((rc = q.Step()) == SQLITE_ROW) {
      const auto row_version = static_cast<std::uint64_t>(q.Int(0));
      const auto stack = static_cast<HistoryStack>(q.Int(1));
      const std::string_view data = q.Blob(2);
      const bool replay = row_version > static_cast<std::uint64_t>(snapshot_version);
      if (!replay && stack == HistoryStack::kNone) continue;
      if (static_cast<std::uint64_t>(q.Int(3)) != Checksum(data)) {
        return Damaged(sid, absl::StrCat("journal entry ", row_version, " fails its checksum"));
      }
      absl::StatusOr<Delta> delta = DecodeDelta(data);
      if (!delta.ok() || delta->version != row_version) {
        return Damaged(sid, absl::StrCat("journal entry ", row_version, " is malformed"));
      }
      if (replay) {
        if (row_version != version + 1) {
          return Damaged(sid,
                         absl::StrCat("journal jumps from version ", version, " to ", row_version));
        }
        if (auto s = ApplyDelta(*delta, &points); !s.ok()) {
          return Damaged(
              sid, absl::StrCat("journal entry ", row_version, " does not apply: ", s.message()));
        }
        version = row_version;
      }
      auto shared = std::make_shared<const Delta>(*std::move(delta));
      if (stack == HistoryStack::kUndo) out.undo.push_back(std::move(shared));
      if (stack == HistoryStack::kRedo) out.redo.push_back(std::move(shared));
    }
    if (rc != SQLITE_DONE) return db_->Error("reading the journal");
    if (version != out.summary.version) {
      return Damaged(sid, absl::StrCat("the meta row says version ", out.summary.version,
                                       " but the journal ends at ", version));
    }
    out.version = version;
  }

  {
    auto stmt = db_->Prepare("SELECT client, ids, checksum FROM selections");
    if (!stmt.ok()) return stmt.status();
    Statement q(*stmt);
    int rc;
    while ((rc = q.Step()) == SQLITE_ROW) {
      const std::string client(q.Text(0));
      const std::string_view data = q.Blob(1);
      if (static_cast<std::uint64_t>(q.Int(2)) != Checksum(data) ||
          data.size() % sizeof(PointId) != 0) {
        return Damaged(sid,
                       absl::StrCat("the selection of client '", client, "' fails its checksum"));
      }
      std::vector<PointId> sel(data.size() / sizeof(PointId));
      if (!sel.empty()) std::memcpy(sel.data(), data.data(), data.size());
      Selection selection(std::move(sel));
      selection.Prune(points);
      out.selections.emplace(client, std::move(selection));
    }
    if (rc != SQLITE_DONE) return db_->Error("reading selections");
  }
  out.summary = SummaryOfPoints(out.summary, points);
  out.summary.points = points.size();
  return out;
}

}  // namespace scanclean
