// The robust plane fit of one neighbourhood row that the consensus plane scale of outlier
// removal runs for every row (paper §5.3.1, docs/tools/outliers.md), and the small-sample
// statistics it shares with the classifier. A kernel of core (like FitPlane, on which its
// generic path rests); a header of its own so that its fast path can be tested and measured
// against the generic one.
#ifndef SCANCLEAN_SERVER_CORE_ROW_FIT_H_
#define SCANCLEAN_SERVER_CORE_ROW_FIT_H_

#include <Eigen/Core>
#include <cmath>
#include <cstddef>
#include <span>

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
// Rows up to this long go through the fixed-size kernel of FitRowRobust.
inline constexpr std::size_t kFastRowMax = 32;
// The longest row: points beyond it are not fitted (OutlierOptions::kMaxK may not exceed it).
inline constexpr std::size_t kMaxRowPoints = 256;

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

// The consensus scale's fit of one row (p at the origin of `local`, at most kMaxRowPoints
// points): the least-squares plane refined by kRobustFitPasses passes of
// Tukey's biweight (weights (1 - (r / (kBiweightC s))^2)^2 for r < kBiweightC s, s = 1.4826 *
// the median residual of the previous pass), so that a minority of points off the surface
// (cluster mates, outliers) neither tilts the plane nor inflates the noise estimate. A
// degenerate least-squares fit (dimension < 2), or a pass that would make it one, is kept as it
// is. Distances up to kRoundingUlps float epsilons of `magnitude` (the largest coordinate
// magnitude of the row in scan coordinates) count as 0.
struct RobustRowFit {
  double d = 0.0;      // dist(p, hull), rounding counted as 0
  double noise = 0.0;  // kMeanAbsDeviation / kHalfNormalMedian * median residual
  RowHull hull;        // relative to the origin of `local`
};

// The fit above: TryFitRowRobustFast where it answers, FitRowRobustGeneric otherwise.
RobustRowFit FitRowRobust(std::span<const Eigen::Vector3d> local, float magnitude);

// FitRowRobust of every row: rows[i] (magnitude magnitudes[i]) into out[i], the same results
// bit for bit. Rows of 1..16 points go through the fixed-size kernel RowFitLanes() at a time,
// one row per lane of that many doubles (each lane computes exactly what the one-row kernel
// computes, in the same order): eight where the processor has AVX-512, four where it has AVX2.
void FitRowsRobust(std::span<const std::span<const Eigen::Vector3d>> rows,
                   std::span<const float> magnitudes, std::span<RobustRowFit> out);

// Rows per call of FitRowsRobust's kernel: 8, 4 or 1 (one by one), chosen once per process
// from ActiveSimdLevel() (server/core/simd.h; SCANCLEAN_SIMD=avx2 caps it at 4).
std::size_t RowFitLanes();
// Tests run every width the processor has: `lanes` is rounded down to 8, 4 or 1 and capped
// by the processor. Not while fits run.
void SetRowFitLanesForTesting(std::size_t lanes);

// The fit above through FitPlane and FitPlaneWeighted (server/core/plane_fit.h): every
// degenerate case (too few, coincident, collinear or non-finite points, a pass that turns
// degenerate) is defined here.
RobustRowFit FitRowRobustGeneric(std::span<const Eigen::Vector3d> local, float magnitude);

// The same fit by a fixed-size kernel for rows of 1..kFastRowMax finite points whose every
// pass is well-conditioned planar: structure-of-arrays sums without per-point branches, and the
// normal as the kernel of (C - lambda_min I) with lambda_min found by Halley's method on the
// characteristic polynomial (from the previous pass's normal), checked by its eigen-residual.
// Agrees with FitRowRobustGeneric to rounding: d, noise and the centroid within 1e-9 of the
// row's extent and the normal within 1e-9 (on average 1e-14 on noisy rows; the worst cases,
// about 1e-10, are rows on which a one-ulp change of the input moves the generic result as
// much). Returns false, leaving `out` unspecified, for any row it does not take: non-finite
// points, or a pass whose fit is degenerate or close to it (middle eigenvalue or eigen-gap
// below about 1e-4 of the largest), which FitRowRobust then leaves to the generic path.
bool TryFitRowRobustFast(std::span<const Eigen::Vector3d> local, float magnitude,
                         RobustRowFit* out);

}  // namespace scanclean::row_fit

#endif  // SCANCLEAN_SERVER_CORE_ROW_FIT_H_
