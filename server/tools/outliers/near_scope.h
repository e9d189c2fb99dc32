// Outlier classification of a scope much smaller than the session (a brush) from rows found
// over the points near it: the same scores as over the whole set. Internal to the outliers tool.
#ifndef SCANCLEAN_SERVER_TOOLS_OUTLIERS_NEAR_SCOPE_H_
#define SCANCLEAN_SERVER_TOOLS_OUTLIERS_NEAR_SCOPE_H_

#include <optional>
#include <span>

#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/point_view.h"
#include "server/core/types.h"
#include "server/tools/outliers/outliers.h"

namespace scanclean::outliers_internal {

// A scope much smaller than the set is classified from rows found over the points near it, so
// that the kNN tree covers those instead of the whole session (a brush of 10k points in a
// session of millions), and the result is exactly ClassifyOver's over the whole set.
//
// Why. A row over a subset C is the whole set's row whenever C holds every point of the set
// within the row's (l+k)-th distance over C (distances over a subset are never shorter), and
// KdIndex::Knn breaks ties by slot whatever the tree. The rows needed are those of the scope
// points and of their neighbours outside the scope. C0 = the points in the scope's bounds
// grown by a margin of a few rows' radii; one query per needed row over C0 gives its l+k+1
// nearest there, whose last distance bounds the true row. When that ball lies in the box,
// the C0 list is the row. Otherwise the session grid answers the row within that ball
// (nearest cells first; distances computed as the tree computes them, ties by slot). Every
// list is then the whole set's list, ties included, and each point is queried once. A
// scattered outlier, whose row reaches far, costs a search of its own ball instead of
// growing C0 around the whole scope, and only its row's members join the work. The rows of
// the rows' members outside the scope (and, for the consensus scale, of their rows' members)
// are found the same way, over the same C0.
// Work is numbered over C (C0 and the completed rows' members outside it, ascending slots):
// the numbering keeps the slot order, so ties break as over the whole set, and the row
// lookups are dense arrays.
// Returns nullopt when the whole set should be used (too large a scope, too few points).
std::optional<absl::StatusOr<OutlierScores>> ClassifyNearScope(const PointView& view,
                                                               std::span<const Slot> scope_slots,
                                                               const OutlierOptions& options,
                                                               const Interrupter* interrupter);

}  // namespace scanclean::outliers_internal

#endif  // SCANCLEAN_SERVER_TOOLS_OUTLIERS_NEAR_SCOPE_H_
