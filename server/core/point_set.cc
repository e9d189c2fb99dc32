#include "server/core/point_set.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"

namespace scanclean {

void PointSet::EnableNormals() {
  if (has_normals_) return;
  has_normals_ = true;
  normals_.assign(ids_.size(), Eigen::Vector3f::Zero());
}

void PointSet::EnableColors() {
  if (has_colors_) return;
  has_colors_ = true;
  colors_.assign(ids_.size(), Rgba{});
}

void PointSet::EnableRadii() {
  if (has_radii_) return;
  has_radii_ = true;
  radii_.assign(ids_.size(), 0.0f);
}

void PointSet::DisableNormals() {
  has_normals_ = false;
  normals_.clear();
  normals_.shrink_to_fit();
}

void PointSet::DisableColors() {
  has_colors_ = false;
  colors_.clear();
  colors_.shrink_to_fit();
}

void PointSet::DisableRadii() {
  has_radii_ = false;
  radii_.clear();
  radii_.shrink_to_fit();
}

int PointSet::FindAttribute(std::string_view name) const {
  for (std::size_t i = 0; i < attribute_specs_.size(); ++i) {
    if (attribute_specs_[i].name == name) return static_cast<int>(i);
  }
  return -1;
}

absl::Status PointSet::AddAttribute(const AttributeSpec& spec, int* index) {
  if (spec.name.empty()) return absl::InvalidArgumentError("attribute name must not be empty");
  const int existing = FindAttribute(spec.name);
  if (existing >= 0) {
    if (attribute_specs_[existing].type != spec.type) {
      return absl::InvalidArgumentError(
          absl::StrCat("attribute '", spec.name, "' already exists with type ",
                       AbslView(ScalarTypeName(attribute_specs_[existing].type)), ", not ",
                       AbslView(ScalarTypeName(spec.type))));
    }
    if (index != nullptr) *index = existing;
    return absl::OkStatus();
  }
  attribute_specs_.push_back(spec);
  attribute_values_.emplace_back(ids_.size(), 0.0);
  if (index != nullptr) *index = static_cast<int>(attribute_specs_.size() - 1);
  return absl::OkStatus();
}

std::vector<PointId> PointSet::LiveIds() const {
  std::vector<PointId> out;
  out.reserve(live_count_);
  for (PointId id : ids_) {
    if (id != kInvalidPointId) out.push_back(id);
  }
  return out;
}

std::vector<Slot> PointSet::SlotsInIdOrder() const {
  std::vector<Slot> out;
  out.reserve(live_count_);
  for (Slot s : slot_of_id_) {
    if (s != kNoSlot && !(s & kErasedBit)) out.push_back(s);
  }
  return out;
}

void PointSet::Reserve(std::size_t slots) {
  positions_.reserve(slots);
  ids_.reserve(slots);
  if (has_normals_) normals_.reserve(slots);
  if (has_colors_) colors_.reserve(slots);
  if (has_radii_) radii_.reserve(slots);
  for (auto& column : attribute_values_) column.reserve(slots);
}

Slot PointSet::AppendSlot(PointId id, const Eigen::Vector3f& position) {
  if (ids_.size() >= kErasedBit) return kNoSlot;  // 2^31 slots: compact first.
  const Slot slot = static_cast<Slot>(ids_.size());
  positions_.push_back(position);
  ids_.push_back(id);
  if (has_normals_) normals_.push_back(Eigen::Vector3f::Zero());
  if (has_colors_) colors_.push_back(Rgba{});
  if (has_radii_) radii_.push_back(0.0f);
  for (auto& column : attribute_values_) column.push_back(0.0);
  if (id >= slot_of_id_.size()) {
    // Grow geometrically but never below the id count, so loaders appending in id order
    // pay amortised O(1).
    slot_of_id_.resize(static_cast<std::size_t>(id) + 1, kNoSlot);
  }
  slot_of_id_[id] = slot;
  ++live_count_;
  return slot;
}

Slot PointSet::Add(const Eigen::Vector3f& position) {
  if (next_id_ == kInvalidPointId) return kNoSlot;  // 2^32 - 1 ids issued: exhausted.
  return AppendSlot(next_id_++, position);
}

Slot PointSet::Restore(PointId id, const Eigen::Vector3f& position) {
  if (id == kInvalidPointId || Contains(id)) return kNoSlot;
  if (id >= next_id_) next_id_ = id + 1;
  if (id < slot_of_id_.size() && slot_of_id_[id] != kNoSlot) {
    const Slot old = slot_of_id_[id] & ~kErasedBit;
    if (old < ids_.size() && ids_[old] == kInvalidPointId) {
      ids_[old] = id;
      positions_[old] = position;
      if (has_normals_) normals_[old] = Eigen::Vector3f::Zero();
      if (has_colors_) colors_[old] = Rgba{};
      if (has_radii_) radii_[old] = 0.0f;
      for (auto& column : attribute_values_) column[old] = 0.0;
      slot_of_id_[id] = old;
      ++live_count_;
      return old;
    }
  }
  return AppendSlot(id, position);
}

bool PointSet::Erase(PointId id) {
  const Slot slot = SlotOf(id);
  if (slot == kNoSlot) return false;
  ids_[slot] = kInvalidPointId;
  slot_of_id_[id] = slot | kErasedBit;
  --live_count_;
  return true;
}

namespace {

template <typename T>
void CompactColumn(std::vector<T>& column, const std::vector<Slot>& old_slot_of_new) {
  if (column.empty()) return;
  for (std::size_t i = 0; i < old_slot_of_new.size(); ++i) column[i] = column[old_slot_of_new[i]];
  column.resize(old_slot_of_new.size());
}

}  // namespace

namespace {

template <typename T>
std::vector<T> GatherColumn(const std::vector<T>& column, std::span<const Slot> order) {
  std::vector<T> out;
  if (column.empty()) return out;
  out.resize(order.size());
  for (std::size_t i = 0; i < order.size(); ++i) out[i] = column[order[i]];
  return out;
}

// Gathers in place (one column of scratch at a time).
template <typename T>
void PermuteColumn(std::vector<T>& column, std::span<const Slot> order) {
  if (column.empty()) return;
  std::vector<T> out = GatherColumn(column, order);
  column.swap(out);
}

}  // namespace

bool PointSet::IsLiveSlotOrder(std::span<const Slot> order) const {
  if (order.size() != live_count_) return false;
  std::vector<bool> seen(ids_.size(), false);
  for (Slot s : order) {
    if (s >= ids_.size() || ids_[s] == kInvalidPointId || seen[s]) return false;
    seen[s] = true;
  }
  return true;
}

void PointSet::ReindexIds() {
  for (Slot& entry : slot_of_id_) {
    if (entry & kErasedBit) entry = kNoSlot;  // old slots of erased ids are gone
  }
  for (Slot s = 0; s < ids_.size(); ++s) slot_of_id_[ids_[s]] = s;
}

absl::Status PointSet::Permute(std::span<const Slot> order) {
  if (!IsLiveSlotOrder(order)) {
    return absl::InvalidArgumentError(absl::StrCat("a slot order must list each of the ",
                                                   live_count_, " live slots exactly once (got ",
                                                   order.size(), " entries)"));
  }
  PermuteColumn(positions_, order);
  PermuteColumn(normals_, order);
  PermuteColumn(colors_, order);
  PermuteColumn(radii_, order);
  for (auto& column : attribute_values_) PermuteColumn(column, order);
  PermuteColumn(ids_, order);
  ReindexIds();
  return absl::OkStatus();
}

PointSet PointSet::InIdOrder() const { return Gathered(SlotsInIdOrder()); }

PointSet PointSet::Gathered(std::span<const Slot> order) const {
  PointSet out(origin_);
  out.has_normals_ = has_normals_;
  out.has_colors_ = has_colors_;
  out.has_radii_ = has_radii_;
  out.attribute_specs_ = attribute_specs_;
  out.attribute_values_.resize(attribute_values_.size());
  out.next_id_ = next_id_;
  out.metadata_ = metadata_;
  out.positions_ = GatherColumn(positions_, order);
  out.normals_ = GatherColumn(normals_, order);
  out.colors_ = GatherColumn(colors_, order);
  out.radii_ = GatherColumn(radii_, order);
  for (std::size_t i = 0; i < attribute_values_.size(); ++i) {
    out.attribute_values_[i] = GatherColumn(attribute_values_[i], order);
  }
  out.ids_ = GatherColumn(ids_, order);
  out.slot_of_id_.assign(slot_of_id_.size(), kNoSlot);
  for (Slot s = 0; s < out.ids_.size(); ++s) out.slot_of_id_[out.ids_[s]] = s;
  out.live_count_ = live_count_;
  return out;
}

void PointSet::Compact(std::vector<Slot>* old_slot_of_new) {
  std::vector<Slot> map;
  map.reserve(live_count_);
  for (Slot s = 0; s < ids_.size(); ++s) {
    if (ids_[s] != kInvalidPointId) map.push_back(s);
  }
  CompactColumn(positions_, map);
  CompactColumn(normals_, map);
  CompactColumn(colors_, map);
  CompactColumn(radii_, map);
  for (auto& column : attribute_values_) CompactColumn(column, map);
  CompactColumn(ids_, map);
  ReindexIds();
  if (old_slot_of_new != nullptr) *old_slot_of_new = std::move(map);
}

void PointSet::ShrinkToFit() {
  positions_.shrink_to_fit();
  normals_.shrink_to_fit();
  colors_.shrink_to_fit();
  radii_.shrink_to_fit();
  for (auto& column : attribute_values_) column.shrink_to_fit();
  ids_.shrink_to_fit();
  slot_of_id_.shrink_to_fit();
}

Eigen::AlignedBox3f PointSet::LocalBounds() const {
  Eigen::AlignedBox3f box;
  for (Slot s = 0; s < ids_.size(); ++s) {
    if (ids_[s] != kInvalidPointId) box.extend(positions_[s]);
  }
  return box;
}

std::size_t PointSet::MemoryBytes() const {
  std::size_t bytes = positions_.capacity() * sizeof(Eigen::Vector3f) +
                      normals_.capacity() * sizeof(Eigen::Vector3f) +
                      colors_.capacity() * sizeof(Rgba) + radii_.capacity() * sizeof(float) +
                      ids_.capacity() * sizeof(PointId) + slot_of_id_.capacity() * sizeof(Slot);
  for (const auto& column : attribute_values_) bytes += column.capacity() * sizeof(double);
  return bytes;
}

bool SamePoints(const PointSet& a, const PointSet& b, float tolerance) {
  if (a.size() != b.size()) return false;
  if (a.has_normals() != b.has_normals() || a.has_colors() != b.has_colors() ||
      a.has_radii() != b.has_radii() || a.attributes() != b.attributes()) {
    return false;
  }
  // Compare in the world frame so that sets with different origins can be equal.
  const Eigen::Vector3d shift = a.origin() - b.origin();
  for (Slot sa = 0; sa < a.slot_count(); ++sa) {
    if (!a.is_live(sa)) continue;
    const Slot sb = b.SlotOf(a.id(sa));
    if (sb == kNoSlot) return false;
    const Eigen::Vector3d pa = a.positions()[sa].cast<double>() + shift;
    if ((pa - b.positions()[sb].cast<double>()).cwiseAbs().maxCoeff() > tolerance) return false;
    if (a.has_normals() &&
        (a.normals()[sa] - b.normals()[sb]).cwiseAbs().maxCoeff() > std::max(tolerance, 1e-6f)) {
      return false;
    }
    if (a.has_colors() && !(a.colors()[sa] == b.colors()[sb])) return false;
    if (a.has_radii() && std::abs(a.radii()[sa] - b.radii()[sb]) > tolerance) return false;
    for (std::size_t i = 0; i < a.attributes().size(); ++i) {
      if (a.attribute(static_cast<int>(i))[sa] != b.attribute(static_cast<int>(i))[sb])
        return false;
    }
  }
  return true;
}

}  // namespace scanclean
