// Attribute interpolation for points a tool creates or moves (paper §5.5, §5.6): colours,
// radii and extra scalars blended from nearby original samples.
#ifndef SCANCLEAN_SERVER_CORE_INTERPOLATE_H_
#define SCANCLEAN_SERVER_CORE_INTERPOLATE_H_

#include <Eigen/Core>
#include <span>

#include "server/core/edit.h"
#include "server/core/kd_index.h"
#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean {

// Appends one point at `position` (local) with `normal` to `batch` (which has `set`'s schema,
// see MakeBatchFor): colours, radii and attributes are the inverse-distance-weighted mean
// (weights 1 / (d + eps), d the neighbour's distance from its Neighbor::dist2, eps = 1e-6 *
// the largest distance, so a coincident neighbour dominates) of `neighbors` (live slots of
// `set`). Colours are blended per channel and rounded. Floating-point attributes are blended;
// integer-typed attributes (classification, return numbers, intensity, ...) take the nearest
// neighbour's value, since a blend of class codes means nothing. With no neighbours the
// columns get defaults (white, radius 0, attribute 0). The normal column (when the set has
// one) gets `normal`. Neighbours that are not live or have a non-finite distance are skipped;
// when every neighbour is coincident with `position` they weigh equally. Integer attributes
// break distance ties by the lower slot. `batch->ids` gets kInvalidPointId: the session
// assigns ids to added points, and a tool changing an existing point overwrites it.
void AppendInterpolated(const PointSet& set, std::span<const Neighbor> neighbors,
                        const Eigen::Vector3f& position, const Eigen::Vector3f& normal,
                        PointBatch* batch);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_INTERPOLATE_H_
