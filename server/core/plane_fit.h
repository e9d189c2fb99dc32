// Least-squares plane of a point set (total least squares: centroid and the covariance's
// smallest eigenvector), unweighted and weighted, and the one eigen-analysis of a 3x3
// covariance behind every plane and normal of the code base (FitPlane, normal estimation, the
// spray can's sample plane, the MLS reference plane).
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
  // kCoincidentRatio of the mean squared coordinate; dimension 1 when the middle eigenvalue is
  // at most kCollinearRatio of the largest (a spread ratio of 1e-5, below float precision of
  // the inputs).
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

// The largest eigenvalue of a set's covariance below this fraction of its mean squared
// coordinate: the points coincide (dimension 0).
inline constexpr double kCoincidentRatio = 1e-24;
// The middle eigenvalue at most this fraction of the largest: the points are collinear
// (dimension 1). For covariances accumulated in double from float positions; a caller whose
// moments carry more rounding passes its own ratio to PlaneOfScaledCovariance and says why.
inline constexpr double kCollinearRatio = 1e-10;

// `v` or -v, whichever has its component of largest magnitude positive (the first such axis on
// ties): the sign convention of every fitted normal and axis.
Eigen::Vector3d CanonicalSign(const Eigen::Vector3d& v);

// The plane through `centroid` of a covariance given as `scaled` = covariance / `scale`, with
// `scale` > 0 the largest magnitude of its entries (so that every entry of `scaled` is in
// [-1, 1]). The eigen-decomposition is Eigen's closed form, redone with the iterative solver
// (Householder tridiagonalisation + QR, accurate to rounding relative to the largest
// eigenvalue) when the two smaller eigenvalues are both tiny, where the closed form loses
// about half the digits. Sets `eigenvalues` (ascending, clamped at 0, times `scale`),
// `major_axis` and, with dimension 2, `normal` (both CanonicalSign); with the middle
// eigenvalue at most `collinear_ratio` times the largest, dimension 1 and the normal of a
// line as PlaneFit describes it. Never dimension 0: a caller decides coincidence against its
// own length scale.
PlaneFit PlaneOfScaledCovariance(const Eigen::Vector3d& centroid, const Eigen::Matrix3d& scaled,
                                 double scale, double collinear_ratio = kCollinearRatio);

// Unweighted fit. Non-finite points are ignored.
PlaneFit FitPlane(std::span<const Eigen::Vector3d> points);
// Weighted fit for moving least squares: `weights[i]` belongs to `points[i]` (same size
// required; extra entries of the longer span are ignored). Negative or non-finite weights and
// non-finite points contribute nothing.
PlaneFit FitPlaneWeighted(std::span<const Eigen::Vector3d> points, std::span<const double> weights);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_PLANE_FIT_H_
