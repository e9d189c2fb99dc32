// The robust plane fit of one neighbourhood row that the consensus plane scale of outlier
// removal runs for every row (paper §5.3.1, docs/tools/outliers.md), and the small-sample
// statistics it shares with the classifier. Internal to scanclean_tools; a header of its own so
// that it can be tested and measured on its own.
#ifndef SCANCLEAN_SERVER_TOOLS_ROW_FIT_H_
#define SCANCLEAN_SERVER_TOOLS_ROW_FIT_H_

#include <cmath>
#include <cstddef>
#include <span>

#include <Eigen/Core>

namespace scanclean::row_fit {

// 1.4826 * MAD estimates the standard deviation of a normal distribution.
inline constexpr double kMadToSigma = 1.482602218505602;
// Mean absolute deviation of a normal distribution, in units of its standard deviation.
inline constexpr double kMeanAbsDeviation = 0.7978845608028654;  // sqrt(2 / pi)
// Median of |x| for a standard normal x: the median absolute residual divided by this and
// multiplied by kMeanAbsDeviation estimates the mean absolute residual of Gaussian noise.
inline constexpr double kHalfNormalMedian = 0.6744897501960817;
// Tuning constant of Tukey's biweight (in units of the residuals' robust sigma): 95 %
// efficiency at Gaussian noise.
inline constexpr double kBiweightC = 4.685;
// Reweighting passes of the consensus scale's robust plane fit.
inline constexpr int kRobustFitPasses = 3;
// Distances up to this many float epsilons of the largest coordinate magnitude involved are
// rounding noise of the stored positions.
inline constexpr double kRoundingUlps = 8.0;

// The median of `v` (the mean of the two middle values for an even count); reorders `v`
// unless it holds at most 17 values; 0 when empty.
double MedianInPlace(std::span<double> v);

// The affine hull of a fitted neighbourhood (PlaneFit::DistanceToHull) in scan coordinates:
// what the consensus plane scale keeps of every row's fit.
struct RowHull {
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  Eigen::Vector3d axis = Eigen::Vector3d::UnitZ();  // the normal (plane) or the line direction
  int dimension = -1;

  double Distance(const Eigen::Vector3d& x) const {
    const Eigen::Vector3d d = x - centroid;
    if (dimension == 2) return std::abs(axis.dot(d));
    if (dimension == 1) return (d - axis.dot(d) * axis).norm();
    return d.norm();
  }
};

// The consensus scale's fit of one row (p at the origin of `local`, at most
// OutlierOptions::kMaxK points): the least-squares plane refined by kRobustFitPasses passes of
// Tukey's biweight (weights (1 - (r / (kBiweightC s))^2)^2 for r < kBiweightC s, s = 1.4826 *
// the median residual of the previous pass), so that a minority of points off the surface
// (cluster mates, outliers) neither tilts the plane nor inflates the noise estimate. A
// degenerate least-squares fit (dimension < 2), or a pass that would make it one, is kept as it
// is. Distances up to kRoundingUlps float epsilons of `magnitude` (the largest coordinate
// magnitude of the row in scan coordinates) count as 0.
struct RobustRowFit {
  double d = 0.0;       // dist(p, hull), rounding counted as 0
  double noise = 0.0;   // kMeanAbsDeviation / kHalfNormalMedian * median residual
  RowHull hull;         // relative to the origin of `local`
};

RobustRowFit FitRowRobust(std::span<const Eigen::Vector3d> local, float magnitude);

}  // namespace scanclean::row_fit

#endif  // SCANCLEAN_SERVER_TOOLS_ROW_FIT_H_
