#include "server/core/plane_fit.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>

namespace scanclean {
namespace {

// Below this ratio of the middle to the largest eigenvalue the closed-form solver is not trusted.
constexpr double kDirectSolverFloor = 1e-5;

// Accumulates the fit over (point, weight) pairs produced by `get(i, &p, &w)`.
template <typename Get>
PlaneFit Fit(std::size_t n, Get&& get) {
  PlaneFit fit;
  // First pass: total weight, centroid, and whether every point equals the first.
  double total = 0.0;
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  double sum_norm2 = 0.0;
  bool all_equal = true;
  bool have_first = false;
  Eigen::Vector3d first = Eigen::Vector3d::Zero();
  Eigen::Vector3d p;
  double w;
  for (std::size_t i = 0; i < n; ++i) {
    if (!get(i, &p, &w)) continue;
    if (!have_first) {
      first = p;
      have_first = true;
    } else if (p != first) {
      all_equal = false;
    }
    total += w;
    sum += w * p;
    sum_norm2 += w * p.squaredNorm();
  }
  if (!(total > 0.0)) return fit;
  fit.centroid = sum / total;
  if (all_equal) {
    fit.centroid = first;
    fit.dimension = 0;
    return fit;
  }
  // Second pass: covariance about the centroid.
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (std::size_t i = 0; i < n; ++i) {
    if (!get(i, &p, &w)) continue;
    const Eigen::Vector3d d = p - fit.centroid;
    cov.noalias() += w * (d * d.transpose());
  }
  cov /= total;
  // Scaled to unit magnitude for the eigen-analysis.
  const double scale = cov.cwiseAbs().maxCoeff();
  if (!(scale > 0.0) || !std::isfinite(scale)) {
    fit.dimension = 0;
    return fit;
  }
  const Eigen::Vector3d centroid = fit.centroid;
  fit = PlaneOfScaledCovariance(centroid, cov / scale, scale);
  if (fit.eigenvalues[2] <= kCoincidentRatio * (sum_norm2 / total)) {
    const Eigen::Vector3d eigenvalues = fit.eigenvalues;
    fit = PlaneFit{};
    fit.centroid = centroid;
    fit.eigenvalues = eigenvalues;
    fit.dimension = 0;
  }
  return fit;
}

}  // namespace

Eigen::Vector3d CanonicalSign(const Eigen::Vector3d& v) {
  int axis = 0;
  for (int i = 1; i < 3; ++i) {
    if (std::abs(v[i]) > std::abs(v[axis])) axis = i;
  }
  return v[axis] < 0.0 ? Eigen::Vector3d(-v) : v;
}

PlaneFit PlaneOfScaledCovariance(const Eigen::Vector3d& centroid, const Eigen::Matrix3d& scaled,
                                 double scale, double collinear_ratio) {
  PlaneFit fit;
  fit.centroid = centroid;
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver;
  solver.computeDirect(scaled);
  if (!(solver.eigenvalues()[1] > kDirectSolverFloor * solver.eigenvalues()[2])) {
    solver.compute(scaled);
  }
  const Eigen::Vector3d eigenvalues = solver.eigenvalues().cwiseMax(0.0);
  fit.eigenvalues = eigenvalues * scale;
  fit.major_axis = CanonicalSign(solver.eigenvectors().col(2).normalized());
  if (!(eigenvalues[1] > collinear_ratio * eigenvalues[2])) {
    fit.dimension = 1;
    const Eigen::Vector3d& a = fit.major_axis;
    int least = 0;
    for (int i = 1; i < 3; ++i) {
      if (std::abs(a[i]) < std::abs(a[least])) least = i;
    }
    const Eigen::Vector3d axis = Eigen::Vector3d::Unit(least);
    fit.normal = CanonicalSign((axis - axis.dot(a) * a).normalized());
    return fit;
  }
  fit.dimension = 2;
  fit.normal = CanonicalSign(solver.eigenvectors().col(0).normalized());
  return fit;
}

PlaneFit FitPlane(std::span<const Eigen::Vector3d> points) {
  return Fit(points.size(), [&](std::size_t i, Eigen::Vector3d* p, double* w) {
    if (!points[i].allFinite()) return false;
    *p = points[i];
    *w = 1.0;
    return true;
  });
}

PlaneFit FitPlaneWeighted(std::span<const Eigen::Vector3d> points,
                          std::span<const double> weights) {
  const std::size_t n = std::min(points.size(), weights.size());
  return Fit(n, [&](std::size_t i, Eigen::Vector3d* p, double* w) {
    if (!points[i].allFinite() || !std::isfinite(weights[i]) || !(weights[i] > 0.0)) return false;
    *p = points[i];
    *w = weights[i];
    return true;
  });
}

}  // namespace scanclean
