// Splat radii from local point spacing (used by rendering and by the spray-can coverage test
// r̄/d̄ < 1 of paper §5.6).
#ifndef SCANCLEAN_SERVER_CORE_SPLAT_RADII_H_
#define SCANCLEAN_SERVER_CORE_SPLAT_RADII_H_

#include <span>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean {

struct SplatRadiusOptions {
  int k = 8;           // neighbours whose mean distance sets the radius, 1..1024
  float scale = 1.0f;  // multiplier of the mean distance, > 0 and finite
  int threads = 0;     // worker threads; 0 = all cores
};

// InvalidArgument naming the field and its bound.
absl::Status Validate(const SplatRadiusOptions& options);

// One radius per entry of `slots` (live slots, else InvalidArgument):
//   r = scale * mean distance to the k nearest distinct positions of live points, other
//       than the point's own (copies of a position count once).
// On a regular square grid of spacing h and k = 8 (4 neighbours at h, 4 at sqrt(2) h) this
// is (1 + sqrt(2)) / 2 h ~ 1.21 h, above the covering radius h / sqrt(2), so the discs close
// the surface; and r̄ / d̄ ~ 1 for existing points, the neutral value of the spray-can test
// (paper §5.6, eq. 8), so that test adds points only where the spacing is larger than the
// local radii. The paper computes initial radii from a Voronoi analysis [15]; the
// k-neighbour mean is a cheaper stand-in with the same scale.
//
// So duplicated points (a scan merged twice) get the same radii as the original. A point with no
// neighbour at a positive distance (a single point, or only duplicates) or a non-finite position
// gets the median of the other radii of this call, or 0 when there is none. Never NaN.
//
// Threading: parallel, independent of `threads`. Cancellation returns kCancelled.
absl::StatusOr<std::vector<float>> EstimateSplatRadii(const PointSet& set,
                                                      std::span<const Slot> slots,
                                                      const SplatRadiusOptions& options,
                                                      const Interrupter* interrupter = nullptr);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_SPLAT_RADII_H_
