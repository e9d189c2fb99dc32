// Least-squares plane of a point set (total least squares: centroid and the covariance's
// smallest eigenvector), unweighted and weighted.
#ifndef SCANCLEAN_SERVER_CORE_PLANE_FIT_H_
#define SCANCLEAN_SERVER_CORE_PLANE_FIT_H_

#include <Eigen/Core>
#include <cmath>
#include <span>

namespace scanclean {

// The plane minimising the (weighted) sum of squared orthogonal distances, plus what the
// eigen-decomposition of the covariance tells about the set.
struct PlaneFit {
  // Weighted mean of the points; the plane passes through it.
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  // Unit normal (eigenvector of the smallest covariance eigenvalue). Sign convention: its
  // component of largest magnitude is positive (the first such axis on ties), so the result
  // does not depend on the eigen solver's sign choice.
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
  // Unit direction of the largest eigenvalue (the line of a collinear set), same sign rule.
  Eigen::Vector3d major_axis = Eigen::Vector3d::UnitX();
  // Covariance eigenvalues (weighted, divided by the total weight), ascending. The smallest
  // is the mean squared distance to the plane.
  Eigen::Vector3d eigenvalues = Eigen::Vector3d::Zero();
  // Affine dimension of the set, up to rounding:
  //  -1  empty (or zero total weight): centroid 0, normal +z;
  //   0  all points coincide: the plane through them with normal +z (any plane fits);
  //   1  collinear: the plane is not unique; `normal` is the unit vector orthogonal to the
  //      line that is closest to the coordinate axis least aligned with it;
  //   2  planar or spread in 3D: the least-squares plane is well defined.
  // Thresholds: dimension 0 when the points are equal or the largest eigenvalue is below
  // 1e-24 of the mean squared coordinate; dimension 1 when the middle eigenvalue is below
  // 1e-10 of the largest (a spread ratio of 1e-5, below float precision of the inputs).
  int dimension = -1;

  // Signed distance of `x` from the plane.
  double SignedDistance(const Eigen::Vector3d& x) const { return normal.dot(x - centroid); }
  // Distance of `x` from the affine hull the set determines: the plane for dimension 2, the
  // line through the centroid along `major_axis` for dimension 1, the centroid for 0.
  double DistanceToHull(const Eigen::Vector3d& x) const {
    const Eigen::Vector3d d = x - centroid;
    if (dimension == 2) return std::abs(normal.dot(d));
    if (dimension == 1) return (d - major_axis.dot(d) * major_axis).norm();
    return d.norm();
  }
};

// Unweighted fit. Non-finite points are ignored.
PlaneFit FitPlane(std::span<const Eigen::Vector3d> points);
// Weighted fit for moving least squares: `weights[i]` belongs to `points[i]` (same size
// required; extra entries of the longer span are ignored). Negative or non-finite weights and
// non-finite points contribute nothing.
PlaneFit FitPlaneWeighted(std::span<const Eigen::Vector3d> points, std::span<const double> weights);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_PLANE_FIT_H_
