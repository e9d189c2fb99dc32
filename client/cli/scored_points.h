// The points of a classification preview as a point set: the scope's points with their
// outlier criteria as extra attributes, for `scanclean classify --out`.
#ifndef SCANCLEAN_CLIENT_CLI_SCORED_POINTS_H_
#define SCANCLEAN_CLIENT_CLI_SCORED_POINTS_H_

#include <array>
#include <span>

#include "absl/status/statusor.h"
#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean::cli {

// Attribute names, in the order of ScoredPoints' columns.
inline constexpr std::array<const char*, 5> kOutlierAttributes = {
    "outlier_plane", "outlier_miniball", "outlier_reciprocity", "outlier_statistical",
    "outlier_score"};

// A new set (same origin) with the points at `slots` of `points` and every column they have,
// plus one float32 attribute per entry of `columns` (each aligned with `slots`). Its points
// come in ascending id order, the order `export` writes, whatever the order of `slots`.
absl::StatusOr<PointSet> ScoredPoints(const PointSet& points, std::span<const Slot> slots,
                                      const std::array<std::span<const float>, 5>& columns);

}  // namespace scanclean::cli

#endif  // SCANCLEAN_CLIENT_CLI_SCORED_POINTS_H_
