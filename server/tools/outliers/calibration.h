// The calibration of the outlier criteria against an ideal noisy surface (docs/tools/outliers.md,
// "The cut"): where a criterion's distribution over the scope is wider than on such a surface,
// the fixed cut is not calibrated for it and it is weighted down. Internal to the outliers tool.
#ifndef SCANCLEAN_SERVER_TOOLS_OUTLIERS_CALIBRATION_H_
#define SCANCLEAN_SERVER_TOOLS_OUTLIERS_CALIBRATION_H_

#include <cstddef>
#include <span>

#include "server/tools/outliers/outliers.h"

namespace scanclean::outliers_internal {

// Quantiles of each criterion's ratio chi / (1 - chi) that the body is judged by.
inline constexpr double kBodyQuantiles[3] = {0.5, 0.75, 0.9};
// Those quantiles on ideal surfaces: the largest over the tuning members of the evaluation
// family (smooth, bumpy and sharp-edged surfaces, noise 0.05-1 spacing, density varying up to
// 10x, up to 5 % scattered and 3 % clustered outliers), each at its chosen skip. Rows: plane
// fit, miniball, reciprocity, statistical; 0 = not used (the statistical criterion is 0 for
// half of the points by construction).
inline constexpr double kIdealBody[4][3] = {
    {0.953, 1.616, 2.535},
    {0.270, 0.436, 0.656},
    {0.778, 1.286, 2.200},
    {0.0, 1.093, 2.590},
};
// A body wider than the ideal one by more than this factor is not calibrated.
inline constexpr double kBodyTolerance = 1.2;
// A criterion whose body is not calibrated removes at most this share of the scope alone.
inline constexpr double kUncalibratedShare = 0.005;
// Scopes smaller than this are not judged (too few points for a 99.5th percentile).
inline constexpr std::size_t kMinCalibratedScope = 2000;
// Quantiles are read from at most this many scores (every m-th in slot order).
inline constexpr std::size_t kQuantileSample = std::size_t{1} << 17;

// The calibration of `scores` (its four columns over the scope), the cut being `cut`.
OutlierCalibration CalibrateCriteria(const OutlierScores& scores, double cut);

}  // namespace scanclean::outliers_internal

#endif  // SCANCLEAN_SERVER_TOOLS_OUTLIERS_CALIBRATION_H_
