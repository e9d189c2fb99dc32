// KdIndex: a static k-d tree snapshot (paper §4.1), our interface over nanoflann.
#ifndef SCANCLEAN_SERVER_CORE_KD_INDEX_H_
#define SCANCLEAN_SERVER_CORE_KD_INDEX_H_

#include <Eigen/Core>
#include <cstddef>
#include <memory>
#include <span>
#include <vector>

#include "absl/status/status.h"
#include "server/core/hash_grid.h"
#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean {

// A k-d tree over a fixed set of positions, for tools that query a static region many times
// (O(n log n) to build, O(log n) per query). It cannot follow edits: rebuild it instead, or
// use the session's HashGrid for dynamic data.
//
// Two ways to build:
//  - over a span of positions: zero-copy, the tree reads the caller's array, which must stay
//    alive and unchanged until the next Build or destruction. `Neighbor::slot` is the index
//    into the span. Non-finite positions are left out (then the finite ones are copied).
//  - over the live slots of a PointSet: the live, finite positions are copied into tree order
//    (leaf by leaf), which makes each query touch contiguous memory. `Neighbor::slot` is the
//    slot in the set.
//
// Results are sorted by squared distance, ties by slot. Thread-safe for concurrent queries.
class KdIndex {
 public:
  KdIndex();
  ~KdIndex();
  KdIndex(KdIndex&&) noexcept;
  KdIndex& operator=(KdIndex&&) noexcept;

  absl::Status Build(std::span<const Eigen::Vector3f> points);
  absl::Status Build(const PointSet& set);
  // Indexes only `slots` of `set` (live slots with finite positions; others are skipped).
  absl::Status Build(const PointSet& set, std::span<const Slot> slots);
  // Indexes `points` (finite ones) under the given ids: Neighbor::slot is ids[i] for
  // points[i]. InvalidArgument when the spans differ in length.
  absl::Status Build(std::span<const Eigen::Vector3f> points, std::span<const Slot> ids);
  void Clear();

  // Indexed points.
  std::size_t size() const;
  bool empty() const { return size() == 0; }

  // The min(k, size()) nearest points to `query`, ordered by distance, then slot. Of points
  // tied at the k-th distance the lowest slots are kept, so the result does not depend on the
  // tree's shape (an index over a subset returns the same neighbours whenever it holds them).
  void Knn(const Eigen::Vector3f& query, int k, std::vector<Neighbor>* out) const;
  // The points within `radius` of `query` (distance <= radius).
  void Radius(const Eigen::Vector3f& query, float radius, std::vector<Neighbor>* out) const;

  // For a tree built over a PointSet: the indexed slots in tree (leaf) order. Querying in this
  // order is spatially coherent. Empty for a tree built over a span.
  std::span<const Slot> SlotsInTreeOrder() const;

  // Bytes held by the tree and any copied positions.
  std::size_t MemoryBytes() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_KD_INDEX_H_
