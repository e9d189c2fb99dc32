// Normal estimation by local PCA, with orientation towards a viewpoint or by propagation
// (paper §4.2 needs oriented normals; Hoppe et al. 1992 "Surface reconstruction from
// unorganized points" for the propagation; König and Gumhold 2009 "Consistent propagation of
// normal orientations in point clouds" for the agreement across an edge).
#ifndef SCANCLEAN_SERVER_CORE_NORMALS_H_
#define SCANCLEAN_SERVER_CORE_NORMALS_H_

#include <Eigen/Core>
#include <optional>
#include <span>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean {

struct NormalOptions {
  int k = 16;  // neighbours of the PCA (the point itself is added), 2..1024
  // Orient every normal towards this point (world coordinates, e.g. the scanner position).
  // Without it, orientation is propagated over the kNN graph.
  std::optional<Eigen::Vector3d> viewpoint;
  int threads = 0;  // worker threads; 0 = all cores
};

// InvalidArgument naming the field and its bound.
absl::Status Validate(const NormalOptions& options);

// One unit normal per entry of `slots` (live slots, else InvalidArgument), from the k nearest
// live points of the whole set plus the point itself.
//
// Estimation: the eigenvector of the smallest eigenvalue of the neighbourhood covariance.
// Degenerate neighbourhoods never give NaN:
//  - fewer than 3 points, all positions equal, or a non-finite query: the point's previous
//    normal when the set has a finite, non-zero one, else (0, 0, 1);
//  - collinear points (second eigenvalue ~ 0): the unit vector perpendicular to the line
//    closest to that same fallback normal.
// Orientation:
//  - with `viewpoint`: n is flipped so that n . (viewpoint - p) >= 0;
//  - otherwise: a best-first traversal (Prim's minimum spanning tree) over the symmetrised
//    kNN graph of the `slots` points (Hoppe et al. 1992), flipping each newly reached normal
//    to agree with its parent. Agreement is measured across the edge, not by n_i . n_j: n_i
//    mirrored across the plane halfway between p_i and p_j (its normal the unit edge
//    direction d) is compared with n_j, a = n_j . (n_i - 2 (n_i . d) d) (after König and
//    Gumhold 2009); the edge costs 1 - |a| + (|n_i . d| + |n_j . d|) / 2, so the tree follows
//    the sheets of the surface before it steps between them. This keeps orientations across
//    creases and thin parts, where n_i . n_j is near 0 or -1 for correctly oriented normals.
//    Each connected
//    component is seeded at a point whose orientation is known: when the scan file recorded a
//    sensor (the VIEWPOINT of an organised PCD, or a VIEWPOINT other than the identity) the
//    point whose normal faces it most squarely, turned towards it; otherwise the point of
//    largest z (ties: first in `slots`), turned to n.z >= 0. On a closed surface this gives
//    outward normals (fandisk: all 6,475 agree with the mesh at k = 16 and at k = 24).
//
// Threading: the neighbour search and PCA are parallel, the propagation sequential; the
// result does not depend on `threads`. Cancellation returns kCancelled.
absl::StatusOr<std::vector<Eigen::Vector3f>> EstimateNormals(
    const PointSet& set, std::span<const Slot> slots, const NormalOptions& options,
    const Interrupter* interrupter = nullptr);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_NORMALS_H_
