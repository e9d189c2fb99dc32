// Edit (what a tool asks for) and Delta (what a session applied, invertible) — DESIGN.md §2.
#ifndef SCANCLEAN_SERVER_CORE_EDIT_H_
#define SCANCLEAN_SERVER_CORE_EDIT_H_

#include <Eigen/Core>
#include <cstdint>
#include <map>
#include <span>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "server/core/point_set.h"

namespace scanclean {

// A batch of points with every column of a PointSet's schema (structure of arrays). Columns a
// set does not have stay empty; `attributes[i]` follows the set's attribute order.
struct PointBatch {
  std::vector<PointId> ids;
  std::vector<Eigen::Vector3f> positions;  // local frame of the session
  std::vector<Eigen::Vector3f> normals;    // empty or size()
  std::vector<Rgba> colors;                // empty or size()
  std::vector<float> radii;                // empty or size()
  std::vector<std::vector<double>> attributes;

  std::size_t size() const { return positions.size(); }
  bool empty() const { return positions.empty(); }
  void Clear();
};

// Copies the points with `ids` (all live) out of `set`, in the given order.
PointBatch GatherPoints(const PointSet& set, std::span<const PointId> ids);
// Makes an empty batch with the columns of `set`'s schema, reserved for `n` points.
PointBatch MakeBatchFor(const PointSet& set, std::size_t n);
// Appends the point at `slot` of `set` to `batch` (which has `set`'s schema).
void AppendPoint(const PointSet& set, Slot slot, PointBatch* batch);
// Makes a batch of `n` points with the columns of `set`'s schema (values to be set by
// CopyPoint, e.g. from several threads, each point once).
PointBatch MakeBatchOfSize(const PointSet& set, std::size_t n);
// Sets point `at` of `batch` (made by MakeBatchOfSize for `set`) to the point at `slot`.
void CopyPoint(const PointSet& set, Slot slot, std::size_t at, PointBatch* batch);

// Optional columns an edit can add to a session (bit mask).
enum ColumnBits : unsigned {
  kNormalColumn = 1u << 0,
  kColorColumn = 1u << 1,
  kRadiusColumn = 1u << 2,
};

// What a mutating tool returns; it never touches the session itself. Applying it is the
// session's job (Session::Apply), which validates it against the current state.
struct Edit {
  // Ids to erase (each must be live).
  std::vector<PointId> removed;
  // New values for existing points (ids must be live, not also removed); full schema.
  PointBatch changed;
  // New points; `added.ids` is ignored: the session assigns fresh ids.
  PointBatch added;
  // Columns (ColumnBits) the session lacks and this edit creates, e.g. normal estimation on a
  // scan without normals. `changed` and `added` then carry those columns.
  unsigned add_columns = 0;
  // Counters the tool reports to the client (e.g. the smoother's "projected" and
  // "plane_fallback"), passed through ApplyResult; not applied, not part of the Delta.
  std::map<std::string, double> stats;

  bool empty() const {
    return removed.empty() && changed.empty() && added.empty() && add_columns == 0;
  }
};

// An edit as applied at one version, with everything needed to invert it. Deltas are what
// the delta log keeps, what subscribers and replicas receive, and what the store journals.
struct Delta {
  std::uint64_t version = 0;  // session version after this delta
  PointBatch removed;         // ids and the values they had
  PointBatch changed_before;  // old values of changed points
  PointBatch changed_after;   // new values, same ids and order as changed_before
  PointBatch added;           // new points with their assigned ids
  unsigned add_columns = 0;   // ColumnBits enabled before the changes are applied
  unsigned drop_columns = 0;  // ColumnBits dropped after the changes (inverse of add_columns)

  bool empty() const {
    return removed.empty() && changed_after.empty() && added.empty() && add_columns == 0 &&
           drop_columns == 0;
  }
  std::size_t point_count() const { return removed.size() + changed_after.size() + added.size(); }
};

// Checks `edit` against `set` (live, distinct ids; batch columns matching the schema; finite
// positions) and captures the old values. Fresh ids for added points start at set.next_id().
// Does not modify `set`.
absl::StatusOr<Delta> MakeDelta(const PointSet& set, const Edit& edit);
// Applies a delta made by MakeDelta (or its inverse) to `set`. The caller guarantees it
// matches the set's state (the session does; a replica applies deltas in version order).
// Columns in add_columns are enabled first, then removals, changes and additions happen, then
// columns in drop_columns are dropped.
absl::Status ApplyDelta(const Delta& delta, PointSet* set);
// The delta that undoes `delta` (version left for the caller to set).
Delta InvertDelta(const Delta& delta);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_EDIT_H_
