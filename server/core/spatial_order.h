// A spatial order of a point set's slots: the Z-order of the cells of its hash grid.
#ifndef SCANCLEAN_SERVER_CORE_SPATIAL_ORDER_H_
#define SCANCLEAN_SERVER_CORE_SPATIAL_ORDER_H_

#include <vector>

#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean {

// The live slots of `set` sorted along a Z-order (Morton) curve over the cells of edge
// `cell_size` that a HashGrid of that edge uses; slots in the same cell keep their relative
// order. Feeding it to `PointSet::Permute` before building the grid makes each cell's slots
// contiguous and neighbouring cells close in memory, so that a query touches a few compact
// ranges of the columns instead of scattered slots. O(n) (radix sort). A non-positive or
// non-finite `cell_size` is replaced by 1, as in HashGrid.
std::vector<Slot> SpatialSlotOrder(const PointSet& set, float cell_size);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_SPATIAL_ORDER_H_
