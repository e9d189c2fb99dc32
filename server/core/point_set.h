// PointSet: the structure-of-arrays point storage of a scan (DESIGN.md §2).
#ifndef SCANCLEAN_SERVER_CORE_POINT_SET_H_
#define SCANCLEAN_SERVER_CORE_POINT_SET_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstddef>
#include <map>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "server/core/types.h"

namespace scanclean {

// One column per attribute, indexed by slot. Positions are float32 relative to a double
// `origin()`, so that UTM/LiDAR coordinates keep their precision (world = origin + position).
// Normals, colours and splat radii are optional columns; extra scalars read from a file
// (intensity, classification, ...) are kept by name with their source type so that export
// writes them back.
//
// Every point has a PointId that never changes. Erasing tombstones the slot (its id becomes
// kInvalidPointId) and `Compact` squeezes tombstones out later; `SlotOf` maps an id to its
// current slot in O(1). Fresh ids come from `next_id()` and are never handed out twice; undo
// uses `Restore` to bring a removed point back under its old id.
//
// Not thread-safe for mutation; concurrent const access is fine.
class PointSet {
 public:
  explicit PointSet(const Eigen::Vector3d& origin = Eigen::Vector3d::Zero()) : origin_(origin) {}

  // --- Frame -------------------------------------------------------------------------------
  const Eigen::Vector3d& origin() const { return origin_; }
  // Sets the origin of an empty set (readers choose it before adding points).
  void set_origin(const Eigen::Vector3d& origin) { origin_ = origin; }
  Eigen::Vector3d ToWorld(const Eigen::Vector3f& local) const {
    return origin_ + local.cast<double>();
  }
  Eigen::Vector3f ToLocal(const Eigen::Vector3d& world) const {
    return (world - origin_).cast<float>();
  }

  // --- Schema ------------------------------------------------------------------------------
  bool has_normals() const { return has_normals_; }
  bool has_colors() const { return has_colors_; }
  bool has_radii() const { return has_radii_; }
  // Adds the column (zero normals, white colours, zero radii) if it is missing.
  void EnableNormals();
  void EnableColors();
  void EnableRadii();
  // Drops the column (undo of an edit that added it).
  void DisableNormals();
  void DisableColors();
  void DisableRadii();

  const std::vector<AttributeSpec>& attributes() const { return attribute_specs_; }
  // Index of the attribute called `name`, or -1.
  int FindAttribute(std::string_view name) const;
  // Adds a column (zeros) and returns its index; an existing name with the same type returns
  // the existing index; the same name with another type is an InvalidArgument error.
  absl::Status AddAttribute(const AttributeSpec& spec, int* index = nullptr);

  // Free-form key/value metadata carried through a round trip (e.g. LAS scale and offset).
  std::map<std::string, std::string>& metadata() { return metadata_; }
  const std::map<std::string, std::string>& metadata() const { return metadata_; }

  // --- Size and ids ------------------------------------------------------------------------
  // Live points.
  std::size_t size() const { return live_count_; }
  bool empty() const { return live_count_ == 0; }
  // Slots including tombstones; valid slot indices are [0, slot_count()).
  std::size_t slot_count() const { return ids_.size(); }
  bool is_live(Slot slot) const { return ids_[slot] != kInvalidPointId; }
  PointId id(Slot slot) const { return ids_[slot]; }
  // Current slot of `id`, or kNoSlot if the id is unknown or erased.
  Slot SlotOf(PointId id) const {
    if (id >= slot_of_id_.size()) return kNoSlot;
    const Slot s = slot_of_id_[id];
    return (s & kErasedBit) ? kNoSlot : s;
  }
  bool Contains(PointId id) const { return SlotOf(id) != kNoSlot; }
  // The id the next `Add` will use; all ids ever issued are below it.
  PointId next_id() const { return next_id_; }
  // Live ids in slot order.
  std::vector<PointId> LiveIds() const;
  // Live slots in ascending id order (one pass over the id table, no sort).
  std::vector<Slot> SlotsInIdOrder() const;

  // --- Columns (slot-indexed; tombstoned slots hold stale values) ---------------------------
  std::span<const Eigen::Vector3f> positions() const { return positions_; }
  std::span<Eigen::Vector3f> mutable_positions() { return positions_; }
  std::span<const Eigen::Vector3f> normals() const { return normals_; }
  std::span<Eigen::Vector3f> mutable_normals() { return normals_; }
  std::span<const Rgba> colors() const { return colors_; }
  std::span<Rgba> mutable_colors() { return colors_; }
  std::span<const float> radii() const { return radii_; }
  std::span<float> mutable_radii() { return radii_; }
  std::span<const double> attribute(int index) const { return attribute_values_[index]; }
  std::span<double> mutable_attribute(int index) { return attribute_values_[index]; }
  std::span<const PointId> ids() const { return ids_; }

  // --- Mutation ----------------------------------------------------------------------------
  void Reserve(std::size_t slots);
  // Appends a point with a fresh id at local `position`; other columns get defaults.
  // Returns the new slot.
  Slot Add(const Eigen::Vector3f& position);
  // Brings back a point under a given id that is not live (undo of an erase, replica deltas).
  // If the id's old slot is still a tombstone (no compaction since the erase) the point goes
  // back into it, so erase/undo cycles leave no tombstones behind; otherwise it is appended.
  // Other columns get defaults. Ids at or above next_id() advance next_id(). Returns kNoSlot
  // if `id` is live or invalid.
  Slot Restore(PointId id, const Eigen::Vector3f& position);
  // Raises next_id() to `id` if it is lower: ids below it are then never issued again (a set
  // rebuilt from a copy keeps the id counter of its source).
  void AdvanceNextId(PointId id) {
    if (id > next_id_) next_id_ = id;
  }
  // Tombstones the point; returns false if the id is not live.
  bool Erase(PointId id);
  // Removes tombstones, preserving the order of live points. If `old_slot_of_new` is given
  // it receives, for each new slot, the slot it came from.
  void Compact(std::vector<Slot>* old_slot_of_new = nullptr);
  // Reorders the slots: new slot i holds the point of old slot `order[i]`, with every column
  // and its id (ids never change; `SlotOf` follows). `order` must list each live slot exactly
  // once; tombstones are dropped, as by `Compact`. InvalidArgument (and nothing changed)
  // otherwise. O(slot_count()); peak extra memory is one column.
  absl::Status Permute(std::span<const Slot> order);
  // A compacted copy whose slots hold the live points in ascending id order (for a set read
  // from a file and not edited since: file order). Every column is gathered once, so this
  // costs about as much as a plain copy followed by `Compact`.
  PointSet InIdOrder() const;
  // Tombstoned share of slots; the session compacts above a threshold.
  double tombstone_ratio() const {
    return ids_.empty() ? 0.0 : 1.0 - static_cast<double>(live_count_) / ids_.size();
  }
  // Releases spare capacity of all columns.
  void ShrinkToFit();

  // Axis-aligned bounds of the live points in the local frame (empty box if none).
  Eigen::AlignedBox3f LocalBounds() const;
  // Bytes held by the columns and the id table (capacity, not size).
  std::size_t MemoryBytes() const;

 private:
  // slot_of_id_ entries of erased ids keep their old slot with this bit set, until Compact.
  static constexpr Slot kErasedBit = Slot{1} << 31;

  Slot AppendSlot(PointId id, const Eigen::Vector3f& position);
  // A copy holding the slots of `order` (each live slot exactly once), in that order.
  PointSet Gathered(std::span<const Slot> order) const;
  // True when `order` lists each live slot exactly once.
  bool IsLiveSlotOrder(std::span<const Slot> order) const;
  // Rebuilds slot_of_id_ from ids_ (erased ids forget their old slot).
  void ReindexIds();

  Eigen::Vector3d origin_;
  bool has_normals_ = false;
  bool has_colors_ = false;
  bool has_radii_ = false;
  std::vector<Eigen::Vector3f> positions_;
  std::vector<Eigen::Vector3f> normals_;
  std::vector<Rgba> colors_;
  std::vector<float> radii_;
  std::vector<AttributeSpec> attribute_specs_;
  std::vector<std::vector<double>> attribute_values_;
  std::vector<PointId> ids_;
  std::vector<Slot> slot_of_id_;
  PointId next_id_ = 0;
  std::size_t live_count_ = 0;
  std::map<std::string, std::string> metadata_;
};

// True when both sets hold the same live ids with equal positions (to `tolerance`, local
// frame), normals, colours, radii and attributes. Slot order is ignored. Used by tests and by
// replicas checking themselves against a server.
bool SamePoints(const PointSet& a, const PointSet& b, float tolerance = 0.0f);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_POINT_SET_H_
