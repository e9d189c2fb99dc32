// The MLS smoother (paper §5.4): moves the points of a scope towards (or, for alpha < 0, away
// from) their MLS projection.
#ifndef SCANCLEAN_SERVER_TOOLS_SMOOTHER_H_
#define SCANCLEAN_SERVER_TOOLS_SMOOTHER_H_

#include <cstddef>
#include <span>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/edit.h"
#include "server/core/interrupter.h"
#include "server/core/mls.h"
#include "server/core/point_view.h"
#include "server/core/types.h"

namespace scanclean {

struct SmoothOptions {
  // Blend towards the MLS projection (dimensionless), in [kMinAlpha, kMaxAlpha]: 1 moves each
  // point onto the surface, 0 changes nothing, negative values enhance detail (unsharp
  // masking, paper §5.4).
  double alpha = 1.0;
  // Border attenuation distance D (world units, >= 0; 0 = off): within D of the scope's border
  // alpha is scaled by the smooth step 3t^2 - 2t^3 of t = distance / D.
  double border = 0.0;
  // The MLS surface (paper §4.2): degree, Gaussian scale h (0 = adaptive), h_scale, k, ...
  // Smoothing defaults: support cut at 2h (weights below e^-4 dropped) and the plane
  // iteration stopped at moves below 1e-3 h, far below the residual noise of a smoothed scan
  // (docs/tools/smooth.md).
  MlsOptions mls = {.cutoff = 2.0, .tolerance = 1e-3};
  // Worker threads; 0 uses every core.
  int threads = 0;

  static constexpr double kMinAlpha = -2.0;
  static constexpr double kMaxAlpha = 2.0;
};

// The options of `smooth`, declared once: alpha, the MLS keys degree, shrink, h, h_scale, k and
// cutoff (MlsOptionList), border, threads.
const OptionList<SmoothOptions>& SmoothOptionList();

// InvalidArgument naming the field and its bound (including the MLS options, as "mls.<key>").
absl::Status Validate(const SmoothOptions& options);

// What a smoothing run did, per scope point.
struct SmoothStats {
  MlsStats mls;                // outcome of each scope point's projection
  std::size_t moved = 0;       // points whose position or normal changed (in the Edit)
  std::size_t attenuated = 0;  // points within `border` of the scope's border
  MlsScaleReport scale;        // how h was chosen (from_data: from the data)
  // With h from the data: h over the projected points, min, 10th, 50th, 90th percentile, max.
  std::vector<double> h_quantiles;
};

// For every live point p of `scope_slots`, computes its MLS projection p' (position and
// normal, MlsSurface::Project) and sets p_smoothed = (1 - a) p + a p' (paper eq. 7), with
// a = alpha, or alpha * s(d / D) within D = `border` of the scope's border, where d is the
// distance from p to its nearest live point outside the scope and s(t) = 3t^2 - 2t^3 (so a
// vanishes at the border and rises smoothly to alpha at depth D). The normal, when the set
// has normals, is blended the same way and renormalised (a point without a normal, i.e. a
// zero one, takes the MLS normal for a > 0); a set without normals stays without. Colours,
// radii and attributes are kept.
//
// The MLS surface is built once from the original positions of the live points in the
// scope's bounding box grown by the MLS support (SlotsNear), so every point projects onto the
// surface of the unmodified data (Jacobi style): the result does not depend on the order of
// the points. Points whose projection falls back to kUnchanged (too few or degenerate
// neighbours, see MlsOutcome) stay where they are; the Edit holds only points that change,
// ids unchanged. Counts go to `stats` and to Edit::stats ("projected", "not_converged",
// "plane_fallback", "unchanged", "moved", "attenuated").
//
// Parallel over points (`threads`); the result does not depend on the thread count.
// Cancellation yields absl::CancelledError and no Edit.
absl::StatusOr<Edit> SmoothMls(const PointView& view, std::span<const Slot> scope_slots,
                               const SmoothOptions& options,
                               const Interrupter* interrupter = nullptr,
                               SmoothStats* stats = nullptr);

class ToolDefinition;
// The registry entry of `smooth`.
const ToolDefinition& SmoothTool();

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_SMOOTHER_H_
