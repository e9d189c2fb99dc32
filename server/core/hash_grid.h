// HashGrid: the dynamic spatial hash of paper §4.1, the session's live index.
#ifndef SCANCLEAN_SERVER_CORE_HASH_GRID_H_
#define SCANCLEAN_SERVER_CORE_HASH_GRID_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstdint>
#include <memory>
#include <span>
#include <vector>

#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean {

// A query result: a slot of the indexed PointSet and its squared distance to the query.
struct Neighbor {
  Slot slot = kNoSlot;
  float dist2 = 0.0f;
};

// The squared distance every spatial search here reports (HashGrid, GridKnn, and KdIndex through
// nanoflann's L2 metric): summed in float over x, y, z in that order, so that lists from any of
// them compare bit for bit (Eigen's squaredNorm may round differently in the last bit).
inline float SquaredDistance(const Eigen::Vector3f& a, const Eigen::Vector3f& b) {
  float result = 0.0f;
  for (int i = 0; i < 3; ++i) {
    const float diff = a[i] - b[i];
    result += diff * diff;
  }
  return result;
}

// Maps cubic cells of side `cell_size` (local frame) to the slots inside them. Insert, erase
// and move are O(1) (each slot remembers its cell and its index there; erase swaps with the
// cell's last entry). Radius and bounded-kNN queries up to `cell_size` visit at most 27 cells
// (only those the query ball overlaps). A box query, or a wider ball, over a range of up to
// 128 cells (or a thin sliver) probes the hash map once per cell of the range, or scans every
// non-empty cell when the grid has fewer. Wider ranges go through a coarse level of 8x8x8-cell
// blocks, each listing its non-empty cells: the cost is then about one probe per block of the
// range plus the non-empty cells of the blocks it overlaps (at most the fine path's probes
// plus one per block), not the cells of the range, so a ball of radius 20 cells around a
// scattered outlier costs its few occupied blocks instead of the 41^3 probes of its bounding
// box. Queries return results in no particular order.
//
// Memory: about 12-14 bytes per indexed point (an 8-byte slot record, a 4-byte entry in one
// shared slot pool, plus the per-cell record, hash entry and coarse-list entry amortised over
// the points of the cell; the coarse blocks' own hash entries are amortised over their
// cells). Cells are keyed by packed 21-bit integer coordinates; coordinates beyond +-2^20
// cells clamp to the outermost cell, which keeps queries exact (just slower out there).
// Points with non-finite coordinates are indexed but never returned by a query.
//
// The grid stores slots, not positions: queries read positions from the PointSet passed in,
// which must be the set the grid indexes. Not thread-safe for mutation; concurrent queries
// are fine.
class HashGrid {
 public:
  // A non-positive or non-finite `cell_size` is replaced by 1.
  explicit HashGrid(float cell_size = 1.0f);
  ~HashGrid();
  HashGrid(HashGrid&&) noexcept;
  HashGrid& operator=(HashGrid&&) noexcept;

  float cell_size() const;
  // Indexed slots.
  std::size_t size() const;
  std::size_t cell_count() const;

  // Clears and indexes every live slot of `set`.
  void Build(const PointSet& set);
  void Clear();
  // Adds `slot` at `position`; the slot must not be indexed already.
  void Insert(Slot slot, const Eigen::Vector3f& position);
  // Removes `slot`; no-op if not indexed.
  void Erase(Slot slot);
  // Updates the cell of `slot` after its position changed.
  void Move(Slot slot, const Eigen::Vector3f& new_position);
  bool Indexed(Slot slot) const;

  // Calls `fn(slot)` for every indexed slot whose position lies in `box` (closed), in no
  // particular order.
  template <typename Fn>
  void ForEachInBox(const PointSet& set, const Eigen::AlignedBox3f& box, Fn&& fn) const;
  // Slots within `radius` of `query` (dist <= radius), unsorted.
  void RadiusSearch(const PointSet& set, const Eigen::Vector3f& query, float radius,
                    std::vector<Neighbor>* out) const;
  // Up to `k` nearest slots within `max_radius`, sorted by distance (ties by slot). Squared
  // distances are summed in float over x, y, z as KdIndex sums them, so a list over the whole
  // set equals the tree's.
  void KnnSearch(const PointSet& set, const Eigen::Vector3f& query, int k, float max_radius,
                 std::vector<Neighbor>* out) const;

  // Bytes held (capacity), for memory accounting.
  std::size_t MemoryBytes() const;

  // Releases spare capacity (e.g. after a large erase).
  void ShrinkToFit();

  // Implementation detail exposed for the template below.
  struct Impl;

 private:
  void CellsInBox(const Eigen::AlignedBox3f& box, std::vector<std::uint32_t>* cells) const;
  std::span<const Slot> CellSlots(std::uint32_t cell) const;

  std::unique_ptr<Impl> impl_;
};

template <typename Fn>
void HashGrid::ForEachInBox(const PointSet& set, const Eigen::AlignedBox3f& box, Fn&& fn) const {
  std::vector<std::uint32_t> cells;
  CellsInBox(box, &cells);
  const auto positions = set.positions();
  for (std::uint32_t cell : cells) {
    for (Slot slot : CellSlots(cell)) {
      if (box.contains(positions[slot])) fn(slot);
    }
  }
}

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_HASH_GRID_H_
