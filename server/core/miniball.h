// Exact smallest enclosing sphere of a small 3D point set (Welzl 1991, move-to-front).
#ifndef SCANCLEAN_SERVER_CORE_MINIBALL_H_
#define SCANCLEAN_SERVER_CORE_MINIBALL_H_

#include <Eigen/Core>
#include <array>
#include <span>
#include <vector>

namespace scanclean {

// A sphere found by SmallestEnclosingSphere.
struct EnclosingSphere {
  Eigen::Vector3d center = Eigen::Vector3d::Zero();
  double radius = 0.0;
  // Number of points on the boundary that determine the sphere (0 for an empty input,
  // 1..4 otherwise). The support is affinely independent, so the centre lies in its affine
  // hull (a single point, the midpoint of two points, the circumcentre of a triangle or of
  // a tetrahedron).
  int support_size = 0;
};

// Reusable solver: keeps its work buffers between calls, so calling Solve once per
// neighbourhood allocates only while the largest input so far grows. Not thread-safe; use one
// per thread.
//
// The smallest enclosing sphere of a finite point set is unique. Solve finds it by Welzl's
// randomised recursion with the move-to-front heuristic (E. Welzl, "Smallest enclosing disks
// (balls and ellipsoids)", 1991; B. Gaertner, "Fast and robust smallest enclosing balls",
// 1999), without approximation: the result is the exact minimum up to double rounding.
// Degenerate inputs are well defined:
//  - empty input: centre 0, radius 0, support 0;
//  - duplicates count once (a repeated point never enlarges the sphere);
//  - one point (or all points equal): that point, radius 0, support 1;
//  - collinear points: the sphere on the two extremes as diameter;
//  - coplanar points: a sphere whose centre lies in their plane (the smallest enclosing
//    circle, lifted).
// The support is kept affinely independent: a boundary candidate that lies (to within
// 1e-12 of the sphere's radius, relatively) in the affine hull of the current support is not
// added, which is where rounding would otherwise make circumcentres blow up. The returned
// radius is the largest distance from the returned centre to an input point, so the sphere
// always contains every finite input point. Non-finite points are ignored.
//
// Coordinates are processed in double relative to the first finite point. The result depends
// only on the input (and its order, at the level of rounding): same input, same bits.
class MiniballSolver {
 public:
  EnclosingSphere Solve(std::span<const Eigen::Vector3d> points);
  EnclosingSphere Solve(std::span<const Eigen::Vector3f> points);

 private:
  EnclosingSphere SolveLocal(const Eigen::Vector3d& origin);
  void MoveToFront(int end, int support);
  bool Push(const Eigen::Vector3d& q, int support);

  std::vector<Eigen::Vector3d> local_;  // input relative to the first finite point
  std::vector<int> order_;              // move-to-front list over local_
  // Support state: for a support of size m, centers_[m] / radius2_[m] are the smallest
  // sphere through support points 0..m-1, and directions_[j] (j >= 1) the component of
  // (support_j - support_0) orthogonal to the earlier directions.
  std::array<Eigen::Vector3d, 4> support_;
  std::array<Eigen::Vector3d, 4> directions_;
  std::array<double, 4> direction_norm2_{};
  std::array<Eigen::Vector3d, 5> centers_;
  std::array<double, 5> radius2_{};
  Eigen::Vector3d center_ = Eigen::Vector3d::Zero();
  double radius2_current_ = -1.0;
  int support_current_ = 0;
};

// One-shot convenience wrappers (allocate a solver per call).
EnclosingSphere SmallestEnclosingSphere(std::span<const Eigen::Vector3d> points);
EnclosingSphere SmallestEnclosingSphere(std::span<const Eigen::Vector3f> points);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_MINIBALL_H_
