// The mean sample spacing of a point sample, for tools that size their work by it (repulsion
// radii, voxels).
#ifndef SCANCLEAN_SERVER_CORE_SPACING_H_
#define SCANCLEAN_SERVER_CORE_SPACING_H_

#include <optional>
#include <span>

#include "server/core/hash_grid.h"
#include "server/core/interrupter.h"
#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean {

// The mean sample spacing s = sqrt(area per point) around `slots` (live slots of `points`),
// from the k-neighbourhood density estimate pi d_k^2 / k with k = 8 (unbiased for the area per
// point of a uniform random sample), averaged over the points that have a neighbour at a
// positive distance within the grid's cell size; neighbours come from `grid` (over `points`).
// 0 when none has; nullopt when cancelled. Parallel on `threads` (0 = all cores); the result
// does not depend on the count.
std::optional<double> EstimateSampleSpacing(const PointSet& points, const HashGrid& grid,
                                            std::span<const Slot> slots, int threads,
                                            const Interrupter* interrupter);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_SPACING_H_
