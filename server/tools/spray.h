// The MLS spray can (paper §5.6): random points inside a brush, projected onto the MLS surface
// of the brush's vicinity and kept where the surface is not yet covered by splats.
#ifndef SCANCLEAN_SERVER_TOOLS_SPRAY_H_
#define SCANCLEAN_SERVER_TOOLS_SPRAY_H_

#include <cstddef>
#include <cstdint>
#include <string_view>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/brush.h"
#include "server/core/edit.h"
#include "server/core/interrupter.h"
#include "server/core/mls.h"
#include "server/core/point_view.h"

namespace scanclean {

// How a projected candidate p is judged, from its k nearest neighbours (original points and
// points accepted earlier in the same request), d̄ their mean distance to p and r̄ their mean
// splat radius.
enum class SprayCoverageTest {
  // Paper eq. 8, r̄/d̄ < 1, and in addition p keeps clear of the splat of each of its k
  // nearest original points: |p - q| > g r_q. The guard stops the tool from filling the random
  // gaps of an irregular but complete sampling, where r̄/d̄ scatters around 1. g = 1.4 where
  // the neighbours surround p or p is level with a boundary of the sampling, falling linearly
  // to 0.8 where p lies 0.6 median radii or more in the open past it (its 2k nearest original
  // points all in one half plane, p that far in front of each along the middle of their
  // angular gap): there the rim's splats reach into a hole over nothing sampled. Radii are capped
  // at 1.3 x their median over the vicinity here,
  // since a hole's rim points have inflated spacing-based radii (docs/tools/spray.md).
  kGuarded,
  // Paper eq. 8 alone, as written.
  kMean,
};

// "guarded" or "mean"; false when unknown. The names and the `test` option share one table.
bool ParseSprayCoverageTest(std::string_view name, SprayCoverageTest* test);
std::string_view SprayCoverageTestName(SprayCoverageTest test);

struct SprayOptions {
  // Random candidates drawn in the brush per request (points), in [1, kMaxCount]. The default
  // fills a brush a few spacings wide in one request.
  int count = 512;
  // Neighbours of the coverage test (points), in [kMinK, kMaxK].
  int k = 8;
  // Seed of the candidate stream. 0 derives one from the brush and the set's next point id, so
  // that repeated strokes at one spot draw fresh candidates while replaying a request on the
  // same state gives the same points; any other value is used as given.
  std::uint64_t seed = 0;
  SprayCoverageTest test = SprayCoverageTest::kGuarded;
  // The MLS surface the candidates are projected onto (paper §4.2): degree, h, h_scale, ...
  // With h = 0 the tool uses one global h for the whole request, h_scale times the spacing
  // of the brush's vicinity (SprayReport::spacing, measured at the rim when the brush is over
  // a hole), instead of the per-point adaptive h: at a candidate inside a hole that one grows
  // to the hole's radius and its support reaches across the creases around the hole
  // (docs/tools/spray.md); mls.k is then unused. The cutoff stays at 3 h here: a candidate in
  // the middle of a hole is a hole radius away from the nearest sample, and the support must
  // still reach the ring of samples around it.
  MlsOptions mls = {.h_scale = 2.5, .cutoff = 3.0};
  // Worker threads for the projections and radius estimates; 0 uses every core.
  int threads = 0;

  static constexpr int kMaxCount = 65536;
  static constexpr int kMinK = 1;
  static constexpr int kMaxK = 64;
};

// The options of `spray`, declared once: count, k, seed (auto: from the brush and the set),
// test, the MLS keys degree, shrink, h and h_scale (MlsOptionList), threads.
const OptionList<SprayOptions>& SprayOptionList();

// InvalidArgument naming the field and its bound (MLS fields as "mls.<field>").
absl::Status Validate(const SprayOptions& options);

// What one request did with its candidates; every drawn candidate lands in exactly one of
// unprojected, outside, covered and added.
struct SprayReport {
  std::size_t vicinity = 0;         // samples of the MLS surface (0: no points near the brush)
  std::size_t candidates = 0;       // candidates drawn
  std::size_t unprojected = 0;      // too far from every sample to be projected (MLS kUnchanged)
  std::size_t outside = 0;          // projected to a point outside the brush
  std::size_t covered = 0;          // rejected by the coverage test
  std::size_t added = 0;            // new points in the Edit
  std::size_t radii_estimated = 0;  // vicinity points without a radius, estimated on the fly
  float spacing = 0.0f;             // local sample spacing used to size the vicinity (local units)
  float h = 0.0f;                   // the MLS Gaussian scale of the request (local units)
  MlsStats mls;                     // outcomes of the candidate projections
};

// Sprays points into `brush` (world coordinates) and returns an Edit that only adds points.
// Paper §5.6:
//  1. `count` candidates uniform in the brush volume (seeded, see SprayOptions::seed);
//  2. each is moved onto the least-squares plane of the samples inside the brush (when there
//     are at least 3) and projected from there onto the MLS surface (§4.2) of the live points
//     within the brush's bounds grown by the MLS support (SlotsNear + MlsSupportMargin), with
//     one Gaussian scale h for the request (SprayOptions::mls, SprayReport::h);
//  3. a projection that leaves the brush is dropped: the brush bounds where points appear;
//  4. the survivors are tested (SprayCoverageTest) in farthest-point order: next the one
//     farthest from every original and every accepted point (ties to the lower candidate
//     index), so a hole fills from its middle outwards and evenly; accepted points count as
//     neighbours of the later candidates, with the median splat radius of the vicinity as their
//     provisional radius, so one request does not pile points on one spot and fills at the density
//     around it.
// New points get the MLS normal (oriented like the neighbouring sample normals), colours and
// attributes interpolated from their k nearest original points (AppendInterpolated), and a
// splat radius from their spacing among the original and new points (EstimateSplatRadii,
// k = 8), times the ratio of radius to spacing of the original points near the brush.
//
// Splat radii: points of the vicinity without a radius (no radius column, or radius <= 0) get
// one estimated on the fly with the `radii` tool's defaults (k = 8, scale 1) over the vicinity;
// the Edit then carries radii only when the set has the column.
//
// Empty input is not an error: an empty set, or a brush with no points near it, yields an
// empty Edit with report->vicinity == 0; candidates too far from the samples count as
// unprojected. Threading: the projections and radius estimates run on `threads` workers; the
// acceptance is sequential in its fixed order, so the result does not depend on the thread
// count. Cancellation yields absl::CancelledError and no Edit (nothing changed). The Edit's
// stats carry the report's vicinity, candidates, unprojected, outside, covered, added, spacing
// and h, so that every client tells an empty brush from a covered surface.
absl::StatusOr<Edit> SprayPoints(const PointView& view, const Brush& brush,
                                 const SprayOptions& options,
                                 const Interrupter* interrupter = nullptr,
                                 SprayReport* report = nullptr);

class ToolDefinition;
// The registry entry of `spray` (ScopePolicy::kBrush: it needs a brush).
const ToolDefinition& SprayTool();

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_SPRAY_H_
