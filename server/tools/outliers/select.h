// The cut of outlier removal (paper §5.3.4, "the points with the highest scores are removed,
// the threshold being interactively defined by the user"): which scope points go for a given
// threshold or percentage of the combined scores, fast enough to follow a slider over millions
// of cached scores.
#ifndef SCANCLEAN_SERVER_TOOLS_OUTLIERS_SELECT_H_
#define SCANCLEAN_SERVER_TOOLS_OUTLIERS_SELECT_H_

#include <cstddef>
#include <span>
#include <vector>

#include "server/core/types.h"
#include "server/tools/outliers/outliers.h"

namespace scanclean {

// The ids to remove, ascending, given the combined score of each id (`ids[i]` has score
// `combined[i]`; the first min(ids.size(), combined.size()) entries count; ids distinct) and
// the cut of `options` (which must pass Validate):
//   percent   exactly round(percent / 100 * n) ids, the highest scores first, ties by lower
//             id; a NaN score ranks as -1;
//   threshold (or neither: OutlierOptions::kDefaultThreshold) every id with score > threshold
//             (NaN never).
// This is SelectOutliers; the cuts are TopScoredIds and IdsScoredAbove (server/core/scores.h),
// which a client previewing the removal from transported scores uses too.
std::vector<PointId> SelectOutlierIds(std::span<const PointId> ids, std::span<const float> combined,
                                      const OutlierOptions& options);

// How many ids SelectOutliers would return for the same input (slider feedback), without
// building the list: one counting pass for a threshold, none for a percentage.
std::size_t CountOutliers(const OutlierScores& scores, std::span<const float> combined,
                          const OutlierOptions& options);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_OUTLIERS_SELECT_H_
