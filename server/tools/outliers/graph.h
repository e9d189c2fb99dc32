// The neighbourhood rows of a whole-set outlier classification found on a uniform grid: the
// rows BuildKnnGraph finds with its k-d tree, bit for bit, for less work on scans (paper §4.1,
// docs/tools/outliers.md). Internal to the outliers tool.
#ifndef SCANCLEAN_SERVER_TOOLS_OUTLIERS_GRAPH_H_
#define SCANCLEAN_SERVER_TOOLS_OUTLIERS_GRAPH_H_

#include <tbb/task_arena.h>

#include <memory>
#include <span>

#include "absl/status/statusor.h"
#include "server/core/grid_knn.h"
#include "server/core/interrupter.h"
#include "server/core/knn_graph.h"
#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean::outliers_internal {

// The live points of a set with finite positions, ascending slots, on a GridKnn whose cells
// hold about one row of l + k + 1 neighbours, or nothing when such a grid would be much
// coarser than that (a few points very far from the rest): BuildKnnGraph answers then.
class RowGrid {
 public:
  RowGrid(const PointSet& points, int wanted);
  bool usable() const { return usable_; }
  // The graph of `query_slots` (live slots of the set) with k and skip: BuildKnnGraph's rows.
  absl::StatusOr<KnnGraph> Rows(std::span<const Slot> query_slots, int k, int skip,
                                tbb::task_arena& arena, const Interrupter* interrupter) const;

 private:
  const PointSet& points_;
  std::vector<Slot> slots_;  // grid index -> slot
  GridKnn grid_;
  int wanted_ = 0;
  bool usable_ = false;
};

}  // namespace scanclean::outliers_internal

#endif  // SCANCLEAN_SERVER_TOOLS_OUTLIERS_GRAPH_H_
