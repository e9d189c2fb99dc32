// Where a sampling of a surface ends: seen from a place on the surface, whether its nearest
// samples surround it or all lie on one side (past a hole's rim or an open border), and how far
// in the open it is. Used by the spray can's splat guard and by relaxation, which must not
// push particles off the scanned surface.
#ifndef SCANCLEAN_SERVER_CORE_BOUNDARY_H_
#define SCANCLEAN_SERVER_CORE_BOUNDARY_H_

#include <Eigen/Core>
#include <span>
#include <vector>

namespace scanclean {

// How far p lies in the open beyond the sampled surface: seen in the tangent plane of
// `normal`, its neighbours `q` leave an angular gap of at least 180 degrees (all of them in one
// half plane: p is past a boundary, e.g. a hole's rim), and the result is how far p lies in
// front of the nearest of them along the middle of that gap (negative: behind some). -inf
// when the neighbours surround p (no such gap), +inf with fewer than 2. A candidate in a random
// gap of a complete sampling has neighbours all around; one in a notch of a hole's ragged rim
// has rim points beside it, level with it along the gap's middle.
// `angles` is scratch.
float FrontDepth(const Eigen::Vector3f& p, const Eigen::Vector3f& normal,
                 std::span<const Eigen::Vector3f> q, std::vector<float>* angles);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_BOUNDARY_H_
