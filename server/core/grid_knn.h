// GridKnn: exact k-nearest queries over a small fixed point array by a uniform grid, giving
// KdIndex::Knn's answers (same squared distances, ties by index) for well-covered queries.
#ifndef SCANCLEAN_SERVER_CORE_GRID_KNN_H_
#define SCANCLEAN_SERVER_CORE_GRID_KNN_H_

#include <Eigen/Core>
#include <cstdint>
#include <limits>
#include <span>
#include <vector>

#include "server/core/hash_grid.h"
#include "server/core/types.h"

namespace scanclean {

// The points are counting-sorted into cubic cells (each cell one contiguous run). A query
// scans the cells around its own ring by ring (Chebyshev rings of cells) and stops as soon as
// the k-th distance found lies, with a rounding margin, inside the scanned block: no point
// outside the block can then enter or tie the list. The list is kept exactly as KdIndex keeps
// it (squared distances summed in float over x, y, z as the tree's metric does, ranked by
// distance, then index), so a resolved query returns KdIndex::Knn's answer over the same
// points with Neighbor::slot the index into the array. A query off the grid starts from the
// grid's nearest cell. A query whose k-th neighbour lies beyond `max_ring` rings (a scattered
// outlier) is not resolved; with kAllRings every finite query is (each ring costs one
// contiguous run per row of cells, so even a far query scans a few thousand runs at most).
// For dense, spatially ordered queries in a small region (a brush's neighbourhood, 17
// neighbours) this costs less than the tree's descent, and needs no tree build
// (docs/benchmarks.md, outlier preview). Where the processor has AVX2, candidates are
// filtered eight at a time and the list is kept by vector moves (GridKnnWideScan).
class GridKnn {
 public:
  // A `max_ring` that lets the rings grow until the list is known to be complete.
  static constexpr int kAllRings = std::numeric_limits<int>::max();

  GridKnn() = default;
  // Indexes the finite entries of `points` (copied: the array may go away) in cells of side
  // `cell` (> 0; grown when the box would need more than about two cells per point).
  void Build(std::span<const Eigen::Vector3f> points, float cell);

  // Finite points indexed.
  std::size_t size() const { return ids_.size(); }
  float cell() const { return cell_; }

  // The min(k, size()) nearest indexed points to `query` into `out`, ordered by squared
  // distance, then index; true when resolved (see the class comment), false otherwise (`out`
  // then holds nothing meaningful; never for a finite query with kAllRings and no bound).
  // `max_dist2`, when finite, is a bound on the k-th squared distance (e.g. from a nearby query's
  // list and the triangle inequality) that lets most candidates be passed over; a wrong bound never
  // changes an answer, it only leaves the query unresolved. Thread-safe for concurrent queries.
  bool Knn(const Eigen::Vector3f& query, int k, int max_ring, std::vector<Neighbor>* out,
           float max_dist2 = std::numeric_limits<float>::infinity()) const;

 private:
  std::size_t CellIndex(int x, int y, int z) const {
    return (static_cast<std::size_t>(z) * static_cast<std::size_t>(dims_[1]) +
            static_cast<std::size_t>(y)) *
               static_cast<std::size_t>(dims_[0]) +
           static_cast<std::size_t>(x);
  }

  Eigen::Vector3f lo_ = Eigen::Vector3f::Zero();
  float cell_ = 0.0f;
  float inv_cell_ = 0.0f;
  float margin_ = 0.0f;
  int dims_[3] = {0, 0, 0};
  std::vector<std::uint32_t> start_;  // per cell, its first entry; one past the end last
  // Coordinates in cell order, one array per axis (padded by kPad entries of +inf so that
  // the eight-wide scan may read past the last run).
  static constexpr std::size_t kPad = 8;
  std::vector<float> xs_, ys_, zs_;
  std::vector<Slot> ids_;  // index into the input of each entry
};

// Whether GridKnn::Knn tests eight candidates at a time and keeps its list by vector moves
// (where the processor has AVX2, decided once per process) instead of four at a time and an
// insertion loop; the answers are the same either way.
bool GridKnnWideScan();
// Tests run both paths: `wide` is honoured only where the processor has AVX2. Not while
// queries run.
void SetGridKnnWideScanForTesting(bool wide);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_GRID_KNN_H_
