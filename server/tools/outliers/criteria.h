// The four criteria of outlier classification (paper §5.3.1-5.3.3 and the spacing statistic)
// from neighbourhood rows: one body for the whole-set graph and the brush path's rows, so that
// equal rows give identical bits. Internal to the outliers tool.
#ifndef SCANCLEAN_SERVER_TOOLS_OUTLIERS_CRITERIA_H_
#define SCANCLEAN_SERVER_TOOLS_OUTLIERS_CRITERIA_H_

#include <tbb/task_arena.h>

#include <Eigen/Core>
#include <cstdint>
#include <span>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/knn_graph.h"
#include "server/core/point_set.h"
#include "server/core/types.h"
#include "server/tools/outliers/outliers.h"

namespace scanclean::outliers_internal {

// The k and skip of options that ClassifyOutliers has resolved (chosen from the data where
// they were unset) before they reach the paths below.
inline int ChosenK(const OutlierOptions& options) {
  return options.k.value_or(OutlierOptions::kPaperK);
}
inline int ChosenSkip(const OutlierOptions& options) { return options.skip.value_or(0); }

// The four criteria of the scope points `result->slots` (ascending; columns already sized) from
// their rows (`rows` row i for slot i) and the rows of their neighbours outside the scope
// (`extra`, ascending; `extra_rows` row j for extra[j]), every slot indexing `positions`.
// Sets the columns and the reach. One body for the graph build and the brush path's rows,
// so that equal rows give identical bits. Runs in `arena` (the caller's threads). `order`:
// the scope points in spatial order (SpatialOrder) when the caller has it, else empty.
absl::Status ScoreRows(std::span<const Eigen::Vector3f> positions, const KnnGraph& rows,
                       std::span<const Slot> extra, const KnnGraph& extra_rows,
                       const OutlierOptions& options, const Interrupter* interrupter,
                       tbb::task_arena& arena, std::span<const std::uint32_t> order,
                       OutlierScores* result);

// The classification with neighbours drawn from every live point of `points` (options valid).
absl::StatusOr<OutlierScores> ClassifyOver(const PointSet& points,
                                           std::span<const Slot> scope_slots,
                                           const OutlierOptions& options,
                                           const Interrupter* interrupter);

}  // namespace scanclean::outliers_internal

#endif  // SCANCLEAN_SERVER_TOOLS_OUTLIERS_CRITERIA_H_
