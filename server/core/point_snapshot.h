// PointSnapshot: an immutable copy of a PointSet's columns, in chunks shared between versions.
#ifndef SCANCLEAN_SERVER_CORE_POINT_SNAPSHOT_H_
#define SCANCLEAN_SERVER_CORE_POINT_SNAPSHOT_H_

#include <Eigen/Core>
#include <cstddef>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean {

// The points of a session at one committed version, for readers that must not wait for the
// session's writer (exports, downloads, viewers' snapshots, the store's snapshot writer).
//
// Every column is cut into chunks of kChunkSlots slots, each chunk an immutable array held by
// shared_ptr. `Update` makes the snapshot of the next version from this one and the live set:
// only the chunks in which some slot changed are copied, every other chunk is shared. An edit
// that touches t slots in c chunks costs O(c · kChunkSlots) per changed column plus
// O(slot_count / kChunkSlots) for the chunk tables, whatever the size of the set; an erase
// copies only id chunks (the other columns of a tombstone keep their values). Slots and
// tombstones are those of the PointSet the snapshot was taken from.
//
// Immutable once made: any number of threads may read one snapshot.
class PointSnapshot {
 public:
  static constexpr std::size_t kChunkSlots = 4096;

  // One chunk: slots [first_slot(), first_slot() + slot_count()) with the accessors of a
  // PointSet, indexed from 0 within the chunk. Absent columns are empty spans.
  class ChunkView {
   public:
    Slot first_slot() const { return first_slot_; }
    std::size_t slot_count() const { return ids_.size(); }
    bool is_live(std::size_t i) const { return ids_[i] != kInvalidPointId; }
    PointId id(std::size_t i) const { return ids_[i]; }
    bool has_normals() const { return owner_->has_normals(); }
    bool has_colors() const { return owner_->has_colors(); }
    bool has_radii() const { return owner_->has_radii(); }
    const std::vector<AttributeSpec>& attributes() const { return owner_->attributes(); }
    std::span<const PointId> ids() const { return ids_; }
    std::span<const Eigen::Vector3f> positions() const { return positions_; }
    std::span<const Eigen::Vector3f> normals() const { return normals_; }
    std::span<const Rgba> colors() const { return colors_; }
    std::span<const float> radii() const { return radii_; }
    std::span<const double> attribute(int index) const { return attributes_[index]; }

   private:
    friend class PointSnapshot;
    const PointSnapshot* owner_ = nullptr;
    Slot first_slot_ = 0;
    std::span<const PointId> ids_;
    std::span<const Eigen::Vector3f> positions_;
    std::span<const Eigen::Vector3f> normals_;
    std::span<const Rgba> colors_;
    std::span<const float> radii_;
    std::vector<std::span<const double>> attributes_;
  };

  // A copy of every column of `points` (O(slot_count)).
  static std::shared_ptr<const PointSnapshot> Of(const PointSet& points);

  // The snapshot of `points` after an edit, sharing every chunk of this one in which no slot
  // of `touched` changed. `touched` lists every slot the edit wrote (in any order; repeats
  // allowed); slots beyond this snapshot's slot_count() are taken as touched. The slots of
  // `points` must still be those of this snapshot (no Compact or Permute since: use Of);
  // columns added or dropped, or a changed attribute list, are copied whole.
  std::shared_ptr<const PointSnapshot> Update(const PointSet& points,
                                              std::span<const Slot> touched) const;

  const Eigen::Vector3d& origin() const { return origin_; }
  bool has_normals() const { return has_normals_; }
  bool has_colors() const { return has_colors_; }
  bool has_radii() const { return has_radii_; }
  const std::vector<AttributeSpec>& attributes() const { return attribute_specs_; }
  const std::map<std::string, std::string>& metadata() const { return *metadata_; }
  PointId next_id() const { return next_id_; }
  std::size_t size() const { return live_count_; }  // live points
  std::size_t slot_count() const { return slot_count_; }
  bool empty() const { return live_count_ == 0; }

  bool is_live(Slot slot) const {
    return (*ids_[slot / kChunkSlots])[slot % kChunkSlots] != kInvalidPointId;
  }

  std::size_t chunk_count() const { return ids_.size(); }
  ChunkView chunk(std::size_t index) const;

  // A compacted PointSet of the live points (same ids, same next_id), in slot order or in
  // ascending id order.
  PointSet ToPointSet() const;
  PointSet ToPointSetInIdOrder() const;

  // Bytes held by the chunks (each counted in full, also when shared with other versions).
  std::size_t MemoryBytes() const;

 private:
  template <typename T>
  using Chunks = std::vector<std::shared_ptr<const std::vector<T>>>;

  PointSnapshot() = default;
  void CopyFrame(const PointSet& points);
  // Appends the live slots of `order` (each a live slot of this snapshot) to `out`.
  void AppendSlots(std::span<const Slot> order, PointSet* out) const;

  Eigen::Vector3d origin_ = Eigen::Vector3d::Zero();
  bool has_normals_ = false;
  bool has_colors_ = false;
  bool has_radii_ = false;
  std::vector<AttributeSpec> attribute_specs_;
  std::shared_ptr<const std::map<std::string, std::string>> metadata_;
  PointId next_id_ = 0;
  std::size_t live_count_ = 0;
  std::size_t slot_count_ = 0;

  Chunks<PointId> ids_;
  Chunks<Eigen::Vector3f> positions_;
  Chunks<Eigen::Vector3f> normals_;  // empty when !has_normals_
  Chunks<Rgba> colors_;
  Chunks<float> radii_;
  std::vector<Chunks<double>> attributes_;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_POINT_SNAPSHOT_H_
