// The cell edge of a session's hash grid, from the point spacing (paper §4.1).
#ifndef SCANCLEAN_SERVER_CORE_CELL_SIZE_H_
#define SCANCLEAN_SERVER_CORE_CELL_SIZE_H_

#include "server/core/point_set.h"

namespace scanclean {

// A cell edge for a session grid: `kCellSizeFactor` times the median nearest-neighbour distance
// of up to `samples` evenly strided live points, so that a cell of a scanned surface holds a
// few tens of points (kCellSizeFactor^2 = 36 on a flat, regular grid; about 20 on irregular
// scans, whose median nearest-neighbour distance is below their mean spacing).
// The samples are every (m / samples)-th of the m live points with finite positions, in slot
// order; each uses the exact distance to its nearest neighbour at a positive distance (zero
// distances, i.e. duplicate positions, are skipped), and samples without one are ignored; the
// first `samples` that have one count. Returns 1 for sets with fewer than two distinct finite
// positions. Never smaller than the extent of the set / 2^21 (the range of the packed cell
// coordinates).
//
// Cost: O(n) with a small constant and no index over all points. The neighbours are found by
// a few passes over the points that collect only those in the 3x3x3 cell blocks around the
// samples, with a block cell edge guessed from the samples' own spacing and doubled or halved
// per sample until the block provably holds the nearest neighbour (typically one or two
// passes). Deterministic.
inline constexpr float kCellSizeFactor = 6.0f;
float EstimateCellSize(const PointSet& set, int samples = 2048);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_CELL_SIZE_H_
