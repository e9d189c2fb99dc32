// The splat radii tool: radii from local point spacing (paper §5.6).
#ifndef SCANCLEAN_SERVER_TOOLS_RADII_TOOL_H_
#define SCANCLEAN_SERVER_TOOLS_RADII_TOOL_H_

#include <span>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/edit.h"
#include "server/core/interrupter.h"
#include "server/core/options.h"
#include "server/core/point_view.h"
#include "server/core/types.h"

namespace scanclean {

struct RadiiToolOptions {
  // Neighbours whose spacing sets a point's radius (points), in [kMinK, kMaxK].
  int k = 8;
  // Factor applied to the spacing-derived radius (dimensionless), in (0, kMaxScale].
  float scale = 1.0f;
  // Worker threads; 0 uses every core.
  int threads = 0;

  static constexpr int kMinK = 1;
  static constexpr int kMaxK = 256;
  static constexpr float kMaxScale = 100.0f;
};

// The options of `radii`, declared once: k, scale, threads.
const OptionList<RadiiToolOptions>& RadiiToolOptionList();

// InvalidArgument naming the field and its bound (RadiiToolOptionList).
absl::Status Validate(const RadiiToolOptions& options);

// Re-estimates the splat radius of every live point in `scope_slots` from the spacing of its
// k nearest neighbours (all live points) and returns an Edit changing those radii, every other
// attribute kept. Adds the radius column when the session lacks it (points outside the scope
// then get radius 0).
//
// Paper §5.6 uses the local sample spacing (the mean neighbour distance d̄) and the splat
// radii r̄ for its coverage test; the estimate itself is EstimateSplatRadii in
// server/core/splat_radii.h. Parallel inside the estimator; the result does not depend on the
// thread count. Cancellation yields absl::CancelledError and no Edit.
absl::StatusOr<Edit> RecomputeSplatRadii(const PointView& view, std::span<const Slot> scope_slots,
                                         const RadiiToolOptions& options,
                                         const Interrupter* interrupter = nullptr);

class ToolDefinition;
// The registry entry of `radii`.
const ToolDefinition& RadiiTool();

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_RADII_TOOL_H_
