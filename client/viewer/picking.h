// Picking: the point drawn under the pointer, and what it holds.
#ifndef SCANCLEAN_CLIENT_VIEWER_PICKING_H_
#define SCANCLEAN_CLIENT_VIEWER_PICKING_H_

#include <optional>
#include <string>

#include "client/viewer/brush_control.h"
#include "client/viewer/camera.h"
#include "server/core/point_set.h"

namespace scanclean::viewer {

// The point whose splat covers the drawn pixel nearest to (x, y) within `window`: of the live
// points projecting within `radius_px` of that pixel, the one at that pixel's depth (each
// splat is drawn at its centre's depth), nearest to it on screen; the front-most one nearest
// to it when none is at the depth (a splat cut by the depth buffer's precision). nullopt when
// nothing is drawn in the window.
std::optional<Slot> PickPoint(const PointSet& set, const Camera& camera, double x, double y,
                              const DepthWindow& window, double radius_px);

// The point at `slot` as JSON: id, world position, and normal, colour, radius and attributes
// where the set has them.
std::string DescribePoint(const PointSet& set, Slot slot);

}  // namespace scanclean::viewer

#endif  // SCANCLEAN_CLIENT_VIEWER_PICKING_H_
