// MLS projection (paper §4.2): the moving-least-squares surface of a point sample and the
// projection of arbitrary points onto it. One operator serves the smoother (§5.4), point
// relaxation (§4.3, §5.5) and the spray can (§5.6).
#ifndef SCANCLEAN_SERVER_CORE_MLS_H_
#define SCANCLEAN_SERVER_CORE_MLS_H_

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/hash_grid.h"
#include "server/core/interrupter.h"
#include "server/core/kd_index.h"
#include "server/core/options.h"
#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean {

struct MlsOptions {
  // Degree of the bivariate polynomial fitted over the reference plane: 2 (paper default) or
  // 1 (the reference plane itself).
  int degree = 2;
  // Gaussian scale h of w_i = exp(-|x_r - p_i|^2 / h^2), in the scan's units. > 0: one global
  // h. 0: per point, from h_scale (below).
  double h = 0.0;
  // With h = 0: > 0 (at most 100) is the paper's adaptive h, h = h_scale * (mean distance from
  // x to its k nearest samples), the k-neighbourhood spacing estimate of Pauly et al. that the
  // paper cites. 0 (the default): h chosen from the data per region, the scale whose
  // leave-one-out prediction error is least (see MlsScaleReport and docs/tools/smooth.md).
  double h_scale = 0.0;
  // Neighbours for the spacing estimates of either rule, in [3, 256].
  int k = 16;
  // Samples farther than cutoff * h from x_r are ignored (their weight is below
  // exp(-cutoff^2)), in units of h. A cut of the paper's Gaussian; the default 3 drops weights
  // below e^-9. The smoother uses 2 (weights below e^-4 = 1.8 %, 2.25x fewer samples; see
  // SmoothOptions).
  double cutoff = 3.0;
  // Reference-plane iteration (paper §4.2): converged when x_r moves by less than
  // tolerance * h between two iterations, or when the distance still to go, estimated from
  // the iteration's contraction q as move |q| / (1 - |q|) (for |q| < 1/2), is below it;
  // otherwise stopped after max_iterations (counted as not converged). After every two plain
  // steps x_r jumps to Aitken's extrapolation of the plane distances; convergence is only
  // declared on a plain step, so the fixed point is the paper's.
  int max_iterations = 20;
  double tolerance = 1e-4;
  // With a cut support (cutoff close to 1) the iteration can cycle: a sample at the cutoff
  // leaves the support and re-enters it on every other plane, and x_r alternates between two
  // places until the cap. When set, a cycle of period 2 (x_r within tolerance * h of where it
  // was two planes before, for two planes in a row) ends the iteration on the plane of the
  // cycle that the capped iteration would end on (same result in fewer planes; counted as not
  // converged, like the cap).
  bool stop_cycles = true;
  // Beyond the paper: with degree 2, blend the polynomial's height and slope at x_r towards
  // those of the plane fitted with the same weights, by the least-squares estimate of the
  // blend with the smallest mean squared error (see ShrinkTowardsPlane in mls_project.cc).
  // Where the samples cannot tell the quadratic terms from noise, the three extra coefficients
  // only add variance, and the result moves towards the plane; where curvature dominates, it
  // stays on the polynomial.
  bool shrink = false;

  static constexpr int kMinK = 3;
  static constexpr int kMaxK = 256;
};

// The MLS options declared once (server/core/options.h): degree, shrink, h (auto: adaptive),
// h_scale, k, cutoff, max_iterations, tolerance. The smoother, relaxation and spray can include
// the keys they expose.
const OptionList<MlsOptions>& MlsOptionList();

// InvalidArgument naming the field ("mls.<key>") and its accepted range.
absl::Status Validate(const MlsOptions& options);

// How one projection ended. Every outcome yields finite values.
enum class MlsOutcome : std::uint8_t {
  kProjected,      // polynomial of the requested degree; converged
  kNotConverged,   // polynomial fitted, but the plane iteration hit max_iterations
  kPlaneFallback,  // degree 2 requested, but fewer than 6 weighted samples or an
                   // ill-conditioned fit (one-sided or collinear in the plane): projected onto
                   // the reference plane instead
  kUnchanged,      // fewer than 3 samples within the cutoff, or a degenerate (collinear or
                   // coincident) neighbourhood: x returned unchanged, normal = hint (or zero)
};

// The projection of one point.
struct MlsProjection {
  Eigen::Vector3f position = Eigen::Vector3f::Zero();  // local frame, like the input
  Eigen::Vector3f normal = Eigen::Vector3f::Zero();    // unit (or zero when kUnchanged)
  float h = 0.0f;                                      // the scale used
  int samples = 0;                                     // samples within the cutoff
  int iterations = 0;                                  // reference-plane iterations
  MlsOutcome outcome = MlsOutcome::kUnchanged;
};

// What MlsSurface::Build chose when h comes from the data (h = 0, h_scale = 0): at a
// subsample of probe samples, the leave-one-out error of the smoother's own fit at a ladder of
// candidate scales (multiples of the local k-neighbour spacing), pooled over regions (cells of
// about kScaleProbesPerRegion probes and their neighbours), the least one per region, and
// between regions a smooth blend of log h (docs/tools/smooth.md).
struct MlsScaleReport {
  bool from_data = false;    // false: a global or the adaptive h, nothing chosen
  std::size_t probes = 0;    // samples the error was measured at
  std::size_t regions = 0;   // cells of the scale field (0: too few samples, adaptive h)
  double region_size = 0.0;  // edge of a region cell (scan units)
  double spacing = 0.0;      // median mean k-neighbour distance at the probes (scan units)
  double noise = 0.0;        // median over regions of the noise sigma estimate (scan units)
  double h_min = 0.0, h_median = 0.0, h_max = 0.0;  // over regions (scan units)
  std::vector<double> levels;                       // the candidate h / local spacing, ascending
  std::vector<double> share;    // per level: share of regions whose choice lies nearest it
  std::size_t projections = 0;  // probe projections made
};

// The h of `projections` (those with h > 0): min, 10th, 50th, 90th percentile, max; empty
// when none has one.
std::vector<double> ScaleQuantiles(std::span<const MlsProjection> projections);
// The stats keys the MLS tools report when h came from the data (scan units for lengths):
// h_min, h_p10, h_p50, h_p90, h_max (the quantiles above), noise (the estimated noise sigma,
// to four significant digits), scale_probes, scale_regions, and share_h<level> for every
// candidate level (the share of regions whose h lies nearest level x the local spacing).
void AddScaleStats(const MlsScaleReport& report, std::span<const double> quantiles,
                   std::map<std::string, double>* stats);

// Outcome counts of a batch, reported by the tools.
struct MlsStats {
  std::size_t projected = 0;
  std::size_t not_converged = 0;
  std::size_t plane_fallback = 0;
  std::size_t unchanged = 0;

  void Add(MlsOutcome outcome);
  void Merge(const MlsStats& other);
  std::size_t total() const { return projected + not_converged + plane_fallback + unchanged; }
};

// The MLS surface of a fixed sample (a snapshot: positions and, when present, normals are
// copied and indexed by a k-d tree). Build it over the live slots near the region a tool
// works on (see SlotsNear); projecting points far from every sample yields kUnchanged.
// Thread-safe for concurrent Project calls.
class MlsSurface {
 public:
  MlsSurface();
  ~MlsSurface();
  MlsSurface(MlsSurface&&) noexcept;
  MlsSurface& operator=(MlsSurface&&) noexcept;

  // Samples: the live slots of `points` in `slots` with finite positions (others skipped).
  // Sample normals (when the set has them) only orient the result (see Project). `threads`
  // (0 = all cores) share the build: the probes of the adaptive h, and for large surfaces the
  // copy of the samples and their cells; the surface is the same for any count.
  static absl::StatusOr<MlsSurface> Build(const PointSet& points, std::span<const Slot> slots,
                                          const MlsOptions& options, int threads = 0);

  const MlsOptions& options() const;
  std::size_t size() const;  // samples
  // How h was chosen (from_data false unless h = 0 and h_scale = 0).
  const MlsScaleReport& scale_report() const;
  // The h a projection at `x` uses when it comes from the data (the scale field), else 0.
  double ChosenH(const Eigen::Vector3f& x) const;

  // Projects `x` (local frame) onto the surface. The normal is oriented to agree with
  // `hint` when given and non-zero, else with the weighted mean of the sample normals, else
  // left as the fit's (sign arbitrary but deterministic). A non-finite `x` comes back as it
  // is (kUnchanged); every other input yields finite values. Allocation-free once the calling
  // thread's scratch buffers have grown to the support size.
  //
  // The support comes from a cell grid private to the surface (cells about as wide as the
  // gathered ball): the calling thread keeps the samples of the 3x3x3 cells around the last
  // query's cell as a candidate block and filters it for every query in the same cell. The
  // adaptive h takes the k nearest samples from that block when the k-th lies inside the
  // block's guaranteed ball (else from a widening grid search): both ways give the same
  // samples in the same order, so results are bitwise identical whatever the call order.
  MlsProjection Project(const Eigen::Vector3f& x,
                        const std::optional<Eigen::Vector3f>& hint = std::nullopt) const;

  // The k-d index over the samples (`Neighbor::slot` is the slot in the PointSet). Built on
  // the first call (thread-safe) from the surface's own copy of the samples; projections do
  // not need it.
  const KdIndex& index() const;

  // A permutation of [0, xs.size()) that visits the points cell by cell of the surface's
  // support grid, so that consecutive Project calls share one gathered candidate block (see
  // Project); ProjectAll uses it. The result of each projection does not depend on the order.
  // `threads` (0 = all cores) share the cell indices of many points; the order is the same
  // for any count.
  std::vector<std::uint32_t> SpatialOrder(std::span<const Eigen::Vector3f> xs,
                                          int threads = 0) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Projects every point of `xs` (hints optional: empty or xs.size()), in parallel
// (`threads`, 0 = all cores; the result does not depend on it). Cancellation, polled between
// blocks, yields absl::CancelledError.
absl::StatusOr<std::vector<MlsProjection>> ProjectAll(const MlsSurface& surface,
                                                      std::span<const Eigen::Vector3f> xs,
                                                      std::span<const Eigen::Vector3f> hints,
                                                      int threads = 0,
                                                      const Interrupter* interrupter = nullptr,
                                                      MlsStats* stats = nullptr);

// How many lanes wide the projection's weight and polynomial passes run, decided once per
// process: 16 where the processor has AVX-512 (foundation and DQ) besides AVX2 and FMA, 8
// with AVX2 and FMA, else 4: ActiveSimdLevel() (server/core/simd.h), so SCANCLEAN_SIMD=avx2
// caps it at 8 and SCANCLEAN_SIMD=baseline forces 4 (tests). The widths agree to rounding,
// not bit for bit.
int MlsPassLanes();

// The live slots of `points` inside `box` (local frame) grown by `margin` on every side,
// ascending, from the hash grid (O(points near the box)).
std::vector<Slot> SlotsNear(const PointSet& points, const HashGrid& grid,
                            const Eigen::AlignedBox3f& box, float margin);

// A margin large enough for MLS support around a region whose samples are ~`spacing` apart:
// cutoff * h for a global h, else cutoff * h_scale * (spacing of the k-th neighbour on a
// surface, ~ sqrt(k / pi) * spacing), with the largest candidate scale as h_scale when h
// comes from the data.
float MlsSupportMargin(const MlsOptions& options, float spacing);

// The largest h / (mean k-neighbour distance) the scale chosen from the data can take.
double MlsLargestScaleFactor();

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_MLS_H_
