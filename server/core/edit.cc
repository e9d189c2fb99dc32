#include "server/core/edit.h"

#include <cmath>

#include "absl/container/flat_hash_set.h"
#include "absl/strings/str_cat.h"
#include "server/core/memory.h"

namespace scanclean {

void PointBatch::Clear() {
  ids.clear();
  positions.clear();
  normals.clear();
  colors.clear();
  radii.clear();
  for (auto& column : attributes) column.clear();
}

PointBatch MakeBatchFor(const PointSet& set, std::size_t n) {
  PointBatch batch;
  // Each column reserved, and large ones backed by huge pages before they are written.
  auto reserve = [n](auto& column) {
    column.reserve(n);
    AdviseHugePages(column.data(), column.capacity() * sizeof(column[0]));
  };
  reserve(batch.ids);
  reserve(batch.positions);
  if (set.has_normals()) reserve(batch.normals);
  if (set.has_colors()) reserve(batch.colors);
  if (set.has_radii()) reserve(batch.radii);
  batch.attributes.resize(set.attributes().size());
  for (auto& column : batch.attributes) reserve(column);
  return batch;
}

void AppendPoint(const PointSet& set, Slot slot, PointBatch* batch) {
  batch->ids.push_back(set.id(slot));
  batch->positions.push_back(set.positions()[slot]);
  if (set.has_normals()) batch->normals.push_back(set.normals()[slot]);
  if (set.has_colors()) batch->colors.push_back(set.colors()[slot]);
  if (set.has_radii()) batch->radii.push_back(set.radii()[slot]);
  for (std::size_t i = 0; i < batch->attributes.size(); ++i) {
    batch->attributes[i].push_back(set.attribute(static_cast<int>(i))[slot]);
  }
}

PointBatch MakeBatchOfSize(const PointSet& set, std::size_t n) {
  PointBatch batch = MakeBatchFor(set, n);  // reserved, large columns on huge pages
  batch.ids.resize(n);
  batch.positions.resize(n);
  if (set.has_normals()) batch.normals.resize(n);
  if (set.has_colors()) batch.colors.resize(n);
  if (set.has_radii()) batch.radii.resize(n);
  for (auto& column : batch.attributes) column.resize(n);
  return batch;
}

void CopyPoint(const PointSet& set, Slot slot, std::size_t at, PointBatch* batch) {
  batch->ids[at] = set.id(slot);
  batch->positions[at] = set.positions()[slot];
  if (set.has_normals()) batch->normals[at] = set.normals()[slot];
  if (set.has_colors()) batch->colors[at] = set.colors()[slot];
  if (set.has_radii()) batch->radii[at] = set.radii()[slot];
  for (std::size_t i = 0; i < batch->attributes.size(); ++i) {
    batch->attributes[i][at] = set.attribute(static_cast<int>(i))[slot];
  }
}

PointBatch GatherPoints(const PointSet& set, std::span<const PointId> ids) {
  PointBatch batch = MakeBatchFor(set, ids.size());
  for (PointId id : ids) {
    const Slot slot = set.SlotOf(id);
    if (slot != kNoSlot) AppendPoint(set, slot, &batch);
  }
  return batch;
}

namespace {

absl::Status CheckBatchSchema(const PointSet& set, unsigned add_columns, const PointBatch& batch,
                              const char* what, bool need_ids) {
  const std::size_t n = batch.size();
  if (need_ids && batch.ids.size() != n) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": ", batch.ids.size(), " ids for ", n, " positions"));
  }
  auto column = [&](std::size_t size, bool has, const char* name) -> absl::Status {
    if (has && size != n) {
      return absl::InvalidArgumentError(
          absl::StrCat(what, ": ", name, " column has ", size, " values for ", n, " points"));
    }
    if (!has && size != 0) {
      return absl::InvalidArgumentError(
          absl::StrCat(what, ": the session has no ", name, " column"));
    }
    return absl::OkStatus();
  };
  const bool normals = set.has_normals() || (add_columns & kNormalColumn);
  const bool colors = set.has_colors() || (add_columns & kColorColumn);
  const bool radii = set.has_radii() || (add_columns & kRadiusColumn);
  if (auto s = column(batch.normals.size(), normals, "normal"); !s.ok()) return s;
  if (auto s = column(batch.colors.size(), colors, "colour"); !s.ok()) return s;
  if (auto s = column(batch.radii.size(), radii, "radius"); !s.ok()) return s;
  if (n > 0 || !batch.attributes.empty()) {
    if (batch.attributes.size() != set.attributes().size()) {
      return absl::InvalidArgumentError(absl::StrCat(what, ": ", batch.attributes.size(),
                                                     " attribute columns, the session has ",
                                                     set.attributes().size()));
    }
    for (std::size_t i = 0; i < batch.attributes.size(); ++i) {
      if (batch.attributes[i].size() != n) {
        return absl::InvalidArgumentError(absl::StrCat(what, ": attribute '",
                                                       set.attributes()[i].name, "' has ",
                                                       batch.attributes[i].size(), " values"));
      }
    }
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (!batch.positions[i].allFinite()) {
      return absl::InvalidArgumentError(
          absl::StrCat(what, ": point ", i, " has a non-finite position"));
    }
  }
  return absl::OkStatus();
}

void EnableColumns(unsigned bits, PointSet* set) {
  if (bits & kNormalColumn) set->EnableNormals();
  if (bits & kColorColumn) set->EnableColors();
  if (bits & kRadiusColumn) set->EnableRadii();
}

void DropColumns(unsigned bits, PointSet* set) {
  if (bits & kNormalColumn) set->DisableNormals();
  if (bits & kColorColumn) set->DisableColors();
  if (bits & kRadiusColumn) set->DisableRadii();
}

void SetPoint(const PointBatch& batch, std::size_t i, Slot slot, PointSet* set) {
  set->mutable_positions()[slot] = batch.positions[i];
  // A column may be missing from the batch only in the inverse of a column-adding delta,
  // where the column is dropped right after.
  if (set->has_normals() && !batch.normals.empty()) set->mutable_normals()[slot] = batch.normals[i];
  if (set->has_colors() && !batch.colors.empty()) set->mutable_colors()[slot] = batch.colors[i];
  if (set->has_radii() && !batch.radii.empty()) set->mutable_radii()[slot] = batch.radii[i];
  for (std::size_t a = 0; a < batch.attributes.size(); ++a) {
    set->mutable_attribute(static_cast<int>(a))[slot] = batch.attributes[a][i];
  }
}

}  // namespace

absl::StatusOr<Delta> MakeDelta(const PointSet& set, const Edit& edit) {
  if ((edit.add_columns & kNormalColumn) && set.has_normals()) {
    return absl::InvalidArgumentError("edit adds a normal column the session already has");
  }
  if ((edit.add_columns & kColorColumn) && set.has_colors()) {
    return absl::InvalidArgumentError("edit adds a colour column the session already has");
  }
  if ((edit.add_columns & kRadiusColumn) && set.has_radii()) {
    return absl::InvalidArgumentError("edit adds a radius column the session already has");
  }
  if (auto s = CheckBatchSchema(set, edit.add_columns, edit.changed, "changed points", true);
      !s.ok()) {
    return s;
  }
  if (auto s = CheckBatchSchema(set, edit.add_columns, edit.added, "added points", false);
      !s.ok()) {
    return s;
  }
  absl::flat_hash_set<PointId> seen;
  seen.reserve(edit.removed.size() + edit.changed.size());
  for (PointId id : edit.removed) {
    if (!set.Contains(id)) {
      return absl::InvalidArgumentError(
          absl::StrCat("removed point ", id, " is not in the session"));
    }
    if (!seen.insert(id).second) {
      return absl::InvalidArgumentError(absl::StrCat("point ", id, " is removed twice"));
    }
  }
  for (PointId id : edit.changed.ids) {
    if (!set.Contains(id)) {
      return absl::InvalidArgumentError(
          absl::StrCat("changed point ", id, " is not in the session"));
    }
    if (!seen.insert(id).second) {
      return absl::InvalidArgumentError(absl::StrCat(
          "point ", id, " appears twice in the edit (changed and removed, or changed twice)"));
    }
  }
  const std::uint64_t fresh_available = static_cast<std::uint64_t>(kInvalidPointId) - set.next_id();
  if (edit.added.size() > fresh_available) {
    return absl::ResourceExhaustedError("the session has run out of point ids");
  }

  Delta delta;
  delta.add_columns = edit.add_columns;
  delta.removed = GatherPoints(set, edit.removed);
  delta.changed_before = GatherPoints(set, edit.changed.ids);
  delta.changed_after = edit.changed;
  delta.added = edit.added;
  delta.added.ids.resize(edit.added.size());
  for (std::size_t i = 0; i < edit.added.size(); ++i) {
    delta.added.ids[i] = set.next_id() + static_cast<PointId>(i);
  }
  return delta;
}

absl::Status ApplyDelta(const Delta& delta, PointSet* set) {
  EnableColumns(delta.add_columns, set);
  for (PointId id : delta.removed.ids) {
    if (!set->Erase(id)) {
      return absl::FailedPreconditionError(absl::StrCat("delta removes unknown point ", id));
    }
  }
  for (std::size_t i = 0; i < delta.changed_after.size(); ++i) {
    const Slot slot = set->SlotOf(delta.changed_after.ids[i]);
    if (slot == kNoSlot) {
      return absl::FailedPreconditionError(
          absl::StrCat("delta changes unknown point ", delta.changed_after.ids[i]));
    }
    SetPoint(delta.changed_after, i, slot, set);
  }
  for (std::size_t i = 0; i < delta.added.size(); ++i) {
    const Slot slot = set->Restore(delta.added.ids[i], delta.added.positions[i]);
    if (slot == kNoSlot) {
      return absl::FailedPreconditionError(
          absl::StrCat("delta adds point ", delta.added.ids[i], " which is already live"));
    }
    SetPoint(delta.added, i, slot, set);
  }
  DropColumns(delta.drop_columns, set);
  return absl::OkStatus();
}

Delta InvertDelta(const Delta& delta) {
  Delta inverse;
  inverse.removed = delta.added;
  inverse.added = delta.removed;
  inverse.changed_before = delta.changed_after;
  inverse.changed_after = delta.changed_before;
  inverse.add_columns = delta.drop_columns;
  inverse.drop_columns = delta.add_columns;
  return inverse;
}

}  // namespace scanclean
