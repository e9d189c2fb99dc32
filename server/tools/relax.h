// Point relaxation (paper §4.3, §5.5): a particle simulation that evens out the distribution
// of the points of a scope over the MLS surface of the original points.
#ifndef SCANCLEAN_SERVER_TOOLS_RELAX_H_
#define SCANCLEAN_SERVER_TOOLS_RELAX_H_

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

struct RelaxOptions {
  // Explicit Euler iterations, each followed by an MLS re-projection, in [1, kMaxIterations].
  int iterations = 10;
  // Repulsion radius r of eq. 1, in the scan's (world) units; 0 derives it from the scope:
  // r = radius_factor * s, s the mean sample spacing sqrt(area per point) of the scope.
  double radius = 0.0;
  // Factor on the spacing for the derived radius (dimensionless), in (0, kMaxRadiusFactor];
  // ignored when `radius` > 0. On a uniform triangular packing of spacing ~1.07 s, 1.5 lets
  // every particle feel its first ring of neighbours and not the second.
  double radius_factor = 1.5;
  // The repulsion radius of the first iteration as a multiple of r (dimensionless), in
  // [1, kMaxRadiusStart]; the radius shrinks linearly to r at the last iteration. A wider
  // radius at first reaches the second ring of neighbours and carries points down a density
  // gradient; the last iterations at r even out the first ring.
  double radius_start = 1.45;
  // Force constant times Euler time step, k * dt (dimensionless, since eq. 1's force is a
  // length), in (0, kMaxStep]. A particle moves by step * sum_i (r - d_i) u_i per iteration,
  // and never by more than kMaxMoveFraction * r_t (this iteration's radius, see radius_start).
  double step = 0.1;
  // n of §4.3: the non-selected points among the n nearest neighbours of each selected point
  // repel but stay fixed; in [1, kMaxFixedK].
  int fixed_k = 32;
  // Original points whose attributes are interpolated at a relaxed position (§5.5), in
  // [1, kMaxAttributeK].
  int attribute_k = 4;
  // The MLS surface the particles are projected onto (paper §4.2): the smoother's (h chosen
  // from the data, support cut at 2 h, moves below 1e-3 h ending the plane iteration).
  MlsOptions mls = {.cutoff = 2.0, .tolerance = 1e-3};
  // Worker threads; 0 uses every core. The result does not depend on it.
  int threads = 0;

  static constexpr int kMaxIterations = 1000;
  static constexpr double kMaxRadiusFactor = 10.0;
  static constexpr double kMaxRadiusStart = 3.0;
  static constexpr double kMaxStep = 0.5;
  static constexpr int kMaxFixedK = 256;
  static constexpr int kMaxAttributeK = 64;
  // The largest displacement of one Euler step, as a fraction of r.
  static constexpr double kMaxMoveFraction = 0.25;
  // A step is refused (the particle stays where it was) when its projection, after the
  // particle's first, lands farther than kMaxProjectionJump r from the Euler position (a fit
  // reaching another sheet or across a sparse gap), or when it ends past a boundary of the original
  // sampling (an open border or a hole's rim: the originals around it all on one side) by more than
  // kMaxUncovered times the larger of r and the local spacing there.
  static constexpr double kMaxProjectionJump = 0.5;
  static constexpr double kMaxUncovered = 0.5;
};

// The options of `relax`, declared once: iterations, radius (auto: from the spacing),
// radius_factor, radius_start, step, fixed_k, attribute_k, the MLS keys degree, shrink, h,
// h_scale and k (MlsOptionList), threads.
const OptionList<RelaxOptions>& RelaxOptionList();

// InvalidArgument naming the field and its bound (including the MLS options, as "mls.<key>").
absl::Status Validate(const RelaxOptions& options);

// What a relaxation did, for reports and tests.
struct RelaxStats {
  std::size_t moved = 0;            // scope points with a finite position (the Edit's size)
  std::size_t fixed = 0;            // non-selected neighbours that repelled but stayed put
  std::size_t skipped = 0;          // scope points with a non-finite position, left unchanged
  std::size_t refused_jumps = 0;    // steps refused as jumps (kMaxProjectionJump), all iterations
  std::size_t refused_outside = 0;  // steps refused past a boundary (kMaxUncovered)
  double radius = 0.0;              // the repulsion radius r used, scan units
  double spacing = 0.0;             // the spacing estimate s of the scope (0 when r was given)
  MlsStats mls;                     // outcomes of the last re-projection
  MlsScaleReport scale;             // how the surface's h was chosen
  std::vector<double> h_quantiles;  // with h from the data: over the last re-projection
};

// Relaxes the live points of `scope_slots` (paper §4.3, §5.5) and returns an Edit changing
// exactly those points (ids kept; every other point untouched). Each iteration:
//   1. every selected particle p_i sums the repulsion of eq. 1, f_i(p) = k (r_t - |p - p_i|)
//      (p_i - p) / |p_i - p|, over the particles p within r_t: the other selected particles at
//      their positions of the previous iteration (Jacobi update) and the fixed points; r_t
//      goes linearly from radius_start * r at the first iteration to r at the last;
//   2. explicit Euler: p_i += step * sum f, in the tangent plane of p_i's normal once it has
//      one, the displacement clamped to kMaxMoveFraction * r_t;
//   3. p_i is projected onto the MLS surface of the ORIGINAL points near the scope; the step
//      is refused (p_i stays) when the projection jumped or the new place lies past a
//      boundary of the original sampling by more than the allowance (kMaxProjectionJump,
//      kMaxUncovered).
// Coincident particles are pushed apart along a direction derived from their two ids (eq. 1
// has no direction for them), so duplicates separate and never yield NaN. Fixed points
// (§4.3): the non-selected points among the `fixed_k` nearest neighbours of each selected
// point, found in the session's hash grid (§4.1); they repel but never move. Across
// iterations the neighbours come from a k-d tree over the moving and fixed particles, rebuilt
// each iteration (the session grid is only read).
// At the final positions: the normal is the MLS surface's (oriented by the point's old normal
// when the set has normals); colours and attributes are interpolated from the `attribute_k`
// nearest original points (AppendInterpolated, §5.5); when the set has splat radii they are
// re-estimated from the new spacing like EstimateSplatRadii (k = 8), scaled by the median
// ratio of the old radii to that estimate on the original points, so a user-chosen radius
// scale survives.
// Where the MLS projection leaves a point unchanged (fewer than 3 original samples nearby) the
// particle keeps its Euler position: there is no surface to go back to.
// Scope points with a non-finite position are left out of the simulation and the Edit. When no
// radius is given and no scope point has a neighbour at a positive distance (nothing to derive
// r from), the Edit carries the points unchanged.
//
// The Edit's `stats` carry the RelaxStats counters ("moved", "fixed", "skipped", "radius",
// "spacing") and the outcomes of the last MLS re-projection ("projected", "not_converged",
// "plane_fallback", "unchanged").
//
// Parallel over particles (`threads`); deterministic and independent of the thread count.
// Cancellation, polled between iterations and blocks, yields absl::CancelledError and no Edit.
absl::StatusOr<Edit> RelaxPoints(const PointView& view, std::span<const Slot> scope_slots,
                                 const RelaxOptions& options,
                                 const Interrupter* interrupter = nullptr,
                                 RelaxStats* stats = nullptr);

class ToolDefinition;
// The registry entry of `relax`.
const ToolDefinition& RelaxTool();

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_RELAX_H_
