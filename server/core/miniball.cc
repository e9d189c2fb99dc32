#include "server/core/miniball.h"

#include <algorithm>
#include <cmath>

namespace scanclean {
namespace {

// A point is outside the current sphere when its squared distance from the centre exceeds
// the squared radius by more than this fraction of it (absorbs rounding of the centre).
constexpr double kOutsideTolerance = 1e-12;
// A boundary candidate whose squared distance from the affine hull of the support is below
// this fraction of the support sphere's squared radius is treated as lying in that hull.
constexpr double kAffineTolerance = 1e-20;

}  // namespace

EnclosingSphere MiniballSolver::Solve(std::span<const Eigen::Vector3d> points) {
  local_.clear();
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  bool have_origin = false;
  for (const Eigen::Vector3d& p : points) {
    if (!p.allFinite()) continue;
    if (!have_origin) {
      origin = p;
      have_origin = true;
    }
    local_.push_back(p - origin);
  }
  EnclosingSphere result = SolveLocal(origin);
  // The radius is measured in the caller's frame, so that containment holds exactly as the
  // caller computes distances.
  double max_d2 = 0.0;
  for (const Eigen::Vector3d& p : points) {
    if (p.allFinite()) max_d2 = std::max(max_d2, (p - result.center).squaredNorm());
  }
  result.radius = std::sqrt(max_d2);
  return result;
}

EnclosingSphere MiniballSolver::Solve(std::span<const Eigen::Vector3f> points) {
  local_.clear();
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  bool have_origin = false;
  for (const Eigen::Vector3f& pf : points) {
    if (!pf.allFinite()) continue;
    const Eigen::Vector3d p = pf.cast<double>();
    if (!have_origin) {
      origin = p;
      have_origin = true;
    }
    local_.push_back(p - origin);
  }
  EnclosingSphere result = SolveLocal(origin);
  double max_d2 = 0.0;
  for (const Eigen::Vector3f& pf : points) {
    if (pf.allFinite())
      max_d2 = std::max(max_d2, (pf.cast<double>() - result.center).squaredNorm());
  }
  result.radius = std::sqrt(max_d2);
  return result;
}

EnclosingSphere MiniballSolver::SolveLocal(const Eigen::Vector3d& origin) {
  EnclosingSphere result;
  const int n = static_cast<int>(local_.size());
  if (n == 0) return result;
  // Later points first: callers pass neighbourhoods sorted by distance from a query, whose
  // far end usually holds the support.
  order_.resize(n);
  for (int i = 0; i < n; ++i) order_[i] = n - 1 - i;
  centers_[0].setZero();
  radius2_[0] = -1.0;  // the empty sphere: every point is outside
  MoveToFront(n, 0);

  result.center = center_ + origin;
  result.support_size = support_current_;
  return result;
}

// Makes the current sphere the smallest one that has the `support` points on its boundary
// and encloses the first `end` points of the move-to-front list.
void MiniballSolver::MoveToFront(int end, int support) {
  center_ = centers_[support];
  radius2_current_ = radius2_[support];
  support_current_ = support;
  if (support == 4) return;
  for (int i = 0; i < end; ++i) {
    const int index = order_[i];
    const Eigen::Vector3d& p = local_[index];
    const double excess = (p - center_).squaredNorm() - radius2_current_;
    if (excess <= kOutsideTolerance * radius2_current_) continue;
    if (!Push(p, support)) continue;
    MoveToFront(i, support + 1);
    // Move the point that forced the sphere to grow to the front of the list.
    std::rotate(order_.begin(), order_.begin() + i, order_.begin() + i + 1);
  }
}

// Adds `q` as support point number `support` and computes the smallest sphere through the
// enlarged support: its centre moves from the previous support sphere's centre along the
// component u of (q - s0) orthogonal to the previous support's affine hull, by t = e / (2|u|^2)
// with e = |q - c|^2 - r^2, which keeps every earlier support point equidistant; the new
// squared radius is r^2 + e t / 2.
bool MiniballSolver::Push(const Eigen::Vector3d& q, int support) {
  if (support == 0) {
    support_[0] = q;
    centers_[1] = q;
    radius2_[1] = 0.0;
    return true;
  }
  Eigen::Vector3d u = q - support_[0];
  for (int j = 1; j < support; ++j) {
    u -= (directions_[j].dot(u) / direction_norm2_[j]) * directions_[j];
  }
  const double z = u.squaredNorm();
  if (!(z > kAffineTolerance * radius2_[support]) || z == 0.0) return false;
  const double e = (q - centers_[support]).squaredNorm() - radius2_[support];
  const double t = e / (2.0 * z);
  support_[support] = q;
  directions_[support] = u;
  direction_norm2_[support] = z;
  centers_[support + 1] = centers_[support] + t * u;
  radius2_[support + 1] = radius2_[support] + 0.5 * e * t;
  return true;
}

EnclosingSphere SmallestEnclosingSphere(std::span<const Eigen::Vector3d> points) {
  MiniballSolver solver;
  return solver.Solve(points);
}

EnclosingSphere SmallestEnclosingSphere(std::span<const Eigen::Vector3f> points) {
  MiniballSolver solver;
  return solver.Solve(points);
}

}  // namespace scanclean
