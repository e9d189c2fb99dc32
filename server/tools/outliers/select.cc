#include "server/tools/outliers/select.h"

#include <algorithm>

#include "server/core/scores.h"

namespace scanclean {

std::vector<PointId> SelectOutlierIds(std::span<const PointId> ids, std::span<const float> combined,
                                      const OutlierOptions& options) {
  const std::size_t n = std::min(ids.size(), combined.size());
  if (options.percent.has_value()) {
    return TopScoredIds(ids, combined, PercentCount(*options.percent, n));
  }
  return IdsScoredAbove(
      ids, combined,
      static_cast<float>(options.threshold.value_or(OutlierOptions::kDefaultThreshold)));
}

std::size_t CountOutliers(const OutlierScores& scores, std::span<const float> combined,
                          const OutlierOptions& options) {
  const std::size_t n = std::min({scores.size(), scores.ids.size(), combined.size()});
  if (options.percent.has_value()) return PercentCount(*options.percent, n);
  const float threshold =
      static_cast<float>(options.threshold.value_or(OutlierOptions::kDefaultThreshold));
  std::size_t count = 0;
  for (std::size_t i = 0; i < n; ++i) count += combined[i] > threshold ? 1 : 0;
  return count;
}

}  // namespace scanclean
