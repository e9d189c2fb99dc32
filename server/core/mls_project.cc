// The MLS projection of one point (MlsSurface::Impl::ProjectWith, paper §4.2): the
// reference-plane iteration with its eigenvector fast path and cycle test, then the degree-2
// fit by its normal equations, with the nested plane fit of the shrunk fit.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <optional>

#include "server/core/mls_internal.h"
#include "server/core/plane_fit.h"

namespace scanclean {
using namespace mls_internal;  // NOLINT(build/namespaces): the MLS sources' own internals
namespace {

// The unit eigenvector of the smallest eigenvalue of the symmetric positive semi-definite
// `a` (largest entry 1 in magnitude, so its largest eigenvalue lies in [1, 3]), without the
// trigonometry of the closed-form solver: the smallest root l0 of the characteristic
// polynomial by Newton's method from 0 (on [0, l0] the polynomial is decreasing and convex,
// so the steps rise monotonically to l0, quadratically near it), then the longest cross
// product of two rows of a - l0 I. False (no answer) when the two smallest eigenvalues lie
// within kEigenGap of each other (the vector is ill-determined, or the neighbourhood is
// collinear or coincident) or Newton does not settle: the caller then asks the general
// solver, which decides those cases.
//
// `guess` (in a's units; <= 0: none) starts Newton nearer to l0, as the previous plane of
// the same projection does: from where the polynomial is still convex and decreasing (left
// of its inflection c2 / 3), a step from the right of l0 lands left of it, and the steps rise
// to l0 from there; elsewhere Newton starts from 0. `*root` receives l0.
//
// A fast path in front of the shared analysis (PlaneOfScaledCovariance, which decides every
// case this declines), not a second copy of it: the outlier classifier's row fit has its own
// fast path (Halley's method, in SIMD lanes, row_fit.h) because each is tuned to its caller's
// warm start and layout, and either changing would change the bits of its results.
bool SmallestEigenvector(const Eigen::Matrix3d& a, double guess, Eigen::Vector3d* out,
                         double* root) {
  constexpr double kEigenGap = 1e-3;
  constexpr int kMaxNewtonSteps = 32;
  const double a00 = a(0, 0), a01 = a(0, 1), a02 = a(0, 2);
  const double a11 = a(1, 1), a12 = a(1, 2), a22 = a(2, 2);
  // det(a - l I) = -l^3 + c2 l^2 - c1 l + c0.
  const double c2 = a00 + a11 + a22;
  const double c1 = (a00 * a11 - a01 * a01) + (a00 * a22 - a02 * a02) + (a11 * a22 - a12 * a12);
  const double c0 =
      a00 * (a11 * a22 - a12 * a12) - a01 * (a01 * a22 - a12 * a02) + a02 * (a01 * a12 - a11 * a02);
  if (!(c0 >= 0.0) || !(c1 > 0.0) || !std::isfinite(c0 + c1 + c2)) return false;
  double l = 0.0;
  if (guess > 0.0 && guess < c2 / 3.0 && (-3.0 * guess + 2.0 * c2) * guess - c1 < 0.0) {
    l = guess;
  }
  bool settled = false;
  // Two steps without a data-dependent exit (from the previous plane's root they usually
  // settle), then steps until one is below 1e-6.
  for (int step = 0; step < 2; ++step) {
    const double p = ((-l + c2) * l - c1) * l + c0;
    const double dp = (-3.0 * l + 2.0 * c2) * l - c1;  // < 0 below l0
    l += dp < 0.0 ? -p / dp : 0.0;
  }
  for (int step = 2; step < kMaxNewtonSteps; ++step) {
    const double p = ((-l + c2) * l - c1) * l + c0;
    const double dp = (-3.0 * l + 2.0 * c2) * l - c1;  // < 0 below l0
    if (!(dp < 0.0)) break;
    const double delta = -p / dp;
    if (!(std::abs(delta) > 1e-6)) {  // the remaining error is about delta^2 / l1: negligible
      settled = true;
      break;
    }
    l += delta;
  }
  if (!settled) return false;
  *root = l;
  // The other two eigenvalues: the roots of l^2 - (c2 - l0) l + c1 - l0 (c2 - l0).
  const double sum = c2 - l;
  const double product = c1 - l * sum;
  const double discriminant = sum * sum - 4.0 * product;
  const double l1 = 0.5 * (sum - std::sqrt(std::max(0.0, discriminant)));
  if (!(l1 - l > kEigenGap)) return false;
  const Eigen::Vector3d r0(a00 - l, a01, a02);
  const Eigen::Vector3d r1(a01, a11 - l, a12);
  const Eigen::Vector3d r2(a02, a12, a22 - l);
  const Eigen::Vector3d x01 = r0.cross(r1);
  const Eigen::Vector3d x02 = r0.cross(r2);
  const Eigen::Vector3d x12 = r1.cross(r2);
  const double n01 = x01.squaredNorm(), n02 = x02.squaredNorm(), n12 = x12.squaredNorm();
  const Eigen::Vector3d& best = n01 >= n02 ? (n01 >= n12 ? x01 : x12) : (n02 >= n12 ? x02 : x12);
  const double length2 = std::max({n01, n02, n12});
  if (!(length2 > 0.0) || !std::isfinite(length2)) return false;
  *out = best / std::sqrt(length2);
  return true;
}

// The degree-1 fit nested in the degree-2 one (same weights, same frame): its coefficients of
// 1, u, v, and (a^-1)_00 - (a_3^-1)_00 for the 6x6 normal matrix a and its leading 3x3 block
// a_3, the variance of the fitted height g(0, 0) that the three quadratic terms add, per
// unit of noise variance.
struct NestedPlane {
  double x[3];
  double extra_variance;
  double plane_variance;  // (a_3^-1)_00: the plane's, per unit of noise variance
};

// Solves the 6x6 normal equations a x = b (a symmetric; only its lower triangle is read) by
// an LDL^T factorisation without pivoting (a is positive semi-definite: a weighted Gram
// matrix). False when the fit is ill-conditioned: a pivot not above kPivotRatio times the
// largest, or a result that is not finite. With `plane`, also the fit over the leading three
// terms (1, u, v), whose factors are the leading part of the same factorisation.
bool SolveNormalEquations(const double (&a)[6][6], const double (&b)[6], double (&x)[6],
                          NestedPlane* plane = nullptr) {
  constexpr int n = 6;
  double l[n][n] = {};
  double d[n];
  double largest = 0.0;
  for (int j = 0; j < n; ++j) {
    double dj = a[j][j];
    for (int k = 0; k < j; ++k) dj -= l[j][k] * l[j][k] * d[k];
    if (!(dj > kPivotRatio * largest)) return false;  // also a NaN
    largest = std::max(largest, dj);
    d[j] = dj;
    const double inv = 1.0 / dj;
    for (int i = j + 1; i < n; ++i) {
      double v = a[i][j];
      for (int k = 0; k < j; ++k) v -= l[i][k] * l[j][k] * d[k];
      l[i][j] = v * inv;
    }
  }
  for (int j = 0; j < n; ++j) {
    if (!(d[j] > kPivotRatio * largest)) return false;
  }
  double y[n];
  for (int i = 0; i < n; ++i) {
    double v = b[i];
    for (int k = 0; k < i; ++k) v -= l[i][k] * y[k];
    y[i] = v;
  }
  for (int i = n - 1; i >= 0; --i) {
    double v = y[i] / d[i];
    for (int k = i + 1; k < n; ++k) v -= l[k][i] * x[k];
    x[i] = v;
  }
  for (int i = 0; i < n; ++i) {
    if (!std::isfinite(x[i])) return false;
  }
  if (plane != nullptr) {
    for (int i = 2; i >= 0; --i) {
      double v = y[i] / d[i];
      for (int k = i + 1; k < 3; ++k) v -= l[k][i] * plane->x[k];
      plane->x[i] = v;
    }
    // z = L^-1 e0; (a^-1)_00 = sum z_i^2 / d_i, and the leading 3x3 block's is the same sum
    // over i < 3.
    double z[n];
    plane->extra_variance = 0.0;
    plane->plane_variance = 0.0;
    for (int i = 0; i < n; ++i) {
      double v = i == 0 ? 1.0 : 0.0;
      for (int k = 0; k < i; ++k) v -= l[i][k] * z[k];
      z[i] = v;
      (i >= 3 ? plane->extra_variance : plane->plane_variance) += v * v / d[i];
    }
  }
  return true;
}

// The shrunk fit (MlsOptions::shrink): the heights g1 (degree 1) and g2 (degree 2) at the
// origin blended as g1 - mu (g1 - g2), mu = max(0, 1 - V / (g1 - g2)^2), V the variance of
// g1 - g2 under the noise alone, and the linear coefficients likewise. For nested least-squares
// fits g1 - g2 has mean b (g1's curvature bias) and variance V, and is uncorrelated with g1, so
// the mean squared error of the blend is (1 - mu)^2 b^2 + var(g1) + mu^2 V, least at
// mu = b^2 / (b^2 + V); (g1 - g2)^2 - V estimates b^2. The noise variance comes from the
// residual of the degree-2 fit, sum w r^2 = sum w f^2 - coeff . fmom, over its effective
// degrees of freedom sum w - 6 sum w^2 / sum w; the weights scale the variances by
// sum w^2 / sum w (exact for equal weights). Leaves coeff alone when the estimate is undefined.
// Returns mu (1 when coeff was left alone).
// The noise variance estimate of the degree-2 fit: its weighted residual over its effective
// degrees of freedom (< 0 when undefined).
double FitNoiseVariance(double total, const double (&spread)[2], const double (&fmom)[6],
                        const double (&coeff)[6]) {
  if (!(total > 0.0)) return -1.0;
  const double dof = total - 6.0 * spread[0] / total;
  if (!(dof > 0.0)) return -1.0;
  double rss = spread[1];
  for (int i = 0; i < 6; ++i) rss -= coeff[i] * fmom[i];
  return std::max(0.0, rss) / dof;
}

double ShrinkTowardsPlane(double total, const double (&spread)[2], const double (&fmom)[6],
                          const NestedPlane& plane, double (&coeff)[6]) {
  const double noise = FitNoiseVariance(total, spread, fmom, coeff);
  if (!(noise >= 0.0)) return 1.0;
  const double ratio = spread[0] / total;
  const double v = noise * ratio * std::max(0.0, plane.extra_variance);
  const double gap = plane.x[0] - coeff[0];
  const double gap2 = gap * gap;
  const double mu = gap2 > v ? 1.0 - v / gap2 : 0.0;
  if (!std::isfinite(mu)) return 1.0;
  for (int i = 0; i < 3; ++i) coeff[i] = plane.x[i] + mu * (coeff[i] - plane.x[i]);
  return mu;
}

// Whether the reference-plane iteration is in a cycle of period 2 at `iteration`: the weights
// of this plane and of the one before were centred within `tolerance` of those two planes
// earlier (`centred_at`, slot iteration % kCycleMemory).
bool InTwoCycle(const std::array<Eigen::Vector3d, kCycleMemory>& centred_at, int iteration,
                double tolerance) {
  if (iteration < kCycleMemory) return false;
  for (int back = 0; back < 2; ++back) {
    const Eigen::Vector3d& now = centred_at[(iteration - back) % kCycleMemory];
    const Eigen::Vector3d& before = centred_at[(iteration - back - 2) % kCycleMemory];
    if (!((now - before).norm() < tolerance)) return false;
  }
  return true;
}

}  // namespace

// One function, longer than the house limit: the reference-plane iteration, the reweighing at
// the final x_r and the degree-2 fit share the gather (its centre and the lambdas over it)
// and the last weighing (its centre, its offset and the weights left in the scratch), which
// separate functions would pass around as a dozen in-out arguments. Its steps are marked by
// the comments below.
MlsProjection MlsSurface::Impl::ProjectWith(const Eigen::Vector3f& x,
                                            const std::optional<Eigen::Vector3f>& hint,
                                            const ProbeControl* probe, ProbeFit* fit) const {
  const double h_fixed = probe != nullptr ? probe->h : 0.0;
  const double tolerance_h = probe != nullptr ? probe->tolerance : options.tolerance;
  const std::int64_t moved_sample = probe != nullptr ? probe->sample : -1;
  MlsProjection result;
  result.position = x;
  Eigen::Vector3f hint_unit = Eigen::Vector3f::Zero();
  if (hint.has_value() && hint->allFinite() && hint->squaredNorm() > 0.0f) {
    hint_unit = hint->normalized();
  }
  result.normal = hint_unit;
  if (!x.allFinite() || positions.empty()) return result;

  Scratch& scratch = ThreadScratch();

  // The candidate block of x's cell; with an adaptive h, the squared distances of its samples
  // to x (the k-NN scale and the first gather use them).
  const float covered = BlockFor(x, &scratch);
  // With an adaptive h the same pass keeps the distances within the usual k-th neighbour
  // reach for MeanKnnDistance.
  const bool from_field = !(h_fixed > 0.0) && FieldScale();
  const bool adaptive = !(h_fixed > 0.0) && !(options.h > 0.0) && !from_field;
  const bool prefilter = adaptive && covered > 0.0f && knn_reach > 0.0f && knn_reach < covered;
  {
    Block& block = scratch.block;
    const std::size_t n = block.index.size();
    if (adaptive) block.d2.resize(n);
    if (prefilter) {
      Buffer<float>& knn = scratch.knn;
      knn.resize(n + kLanes);
      const float r2 = knn_reach * knn_reach;
      std::size_t kept = 0;
#if defined(__x86_64__)
      if (kWideLanes) {
        kept = DistancePass8(block, n, x, r2, block.d2.data(), knn.data());
      } else
#endif
      {
        for (std::size_t i = 0; i < n; ++i) {
          const float d2 = Dist2(block.px[i] - x.x(), block.py[i] - x.y(), block.pz[i] - x.z());
          block.d2[i] = d2;
          knn[kept] = d2;
          kept += d2 <= r2 ? 1 : 0;
        }
      }
      knn.resize(kept);
    } else if (adaptive) {
      for (std::size_t i = 0; i < n; ++i) {
        block.d2[i] = Dist2(block.px[i] - x.x(), block.py[i] - x.y(), block.pz[i] - x.z());
      }
    }
  }

  // Scale h: given, global, from the data's scale field, or h_scale times the mean distance
  // to the k nearest samples.
  double h = h_fixed > 0.0 ? h_fixed : options.h;
  if (from_field) h = field.At(x);
  if (adaptive) {
    const double factor = options.h_scale > 0.0 ? options.h_scale : kFallbackHScale;
    h = factor * MeanKnnDistance(x, covered, &scratch, nullptr, prefilter);
  }
  if (!(h > 0.0) || !std::isfinite(h)) return result;  // all k nearest coincide with x
  result.h = static_cast<float>(h);
  const float neg_inv_h2 = static_cast<float>(-1.0 / (h * h));
  const float cutoff = static_cast<float>(options.cutoff * h);
  const float cutoff2 = cutoff * cutoff;
  const float gather_radius = kGatherSlack * cutoff;

  // The support is gathered once around x and again only when x_r leaves the gathered ball:
  // from the block when its guaranteed ball around the centre holds the gathered one (the
  // same samples in the same order as Gather), else from the grid.
  auto gather_all = [&](const Eigen::Vector3f& center, bool at_x) {
    const Block& block = scratch.block;
    const float cover = std::min((center - block.lo).minCoeff(), (block.hi - center).minCoeff()) -
                        0.01f * cell_size;
    if (gather_radius > cover) {
      Gather(center, gather_radius, &scratch);
      return;
    }
    const float r2 = gather_radius * gather_radius;
    const std::size_t n = block.index.size();
    scratch.index.resize(n + kLanes);
    scratch.gx.resize(n + kLanes);
    scratch.gy.resize(n + kLanes);
    scratch.gz.resize(n + kLanes);
    // At x the block's distances are those of this centre.
    const float* d2 = at_x && adaptive ? block.d2.data() : nullptr;
#if defined(__x86_64__)
    const std::size_t kept =
        kWidestLanes ? FilterBlock16(block, n, center, r2, d2, scratch.index.data(),
                                     scratch.gx.data(), scratch.gy.data(), scratch.gz.data())
        : kWideLanes ? FilterBlock8(block, n, center, r2, d2, scratch.index.data(),
                                    scratch.gx.data(), scratch.gy.data(), scratch.gz.data())
                     : FilterBlockScalar(block, n, center, r2, d2, scratch.index.data(),
                                         scratch.gx.data(), scratch.gy.data(), scratch.gz.data());
#else
    const std::size_t kept =
        FilterBlockScalar(block, n, center, r2, d2, scratch.index.data(), scratch.gx.data(),
                          scratch.gy.data(), scratch.gz.data());
#endif
    scratch.index.resize(kept);
    scratch.Pad(3.0f * gather_radius);
  };
  // A probe's moved sample takes its new place (it stays in the gathered set: it is moved by
  // less than the gather's slack).
  auto gather = [&](const Eigen::Vector3f& center, bool at_x) {
    gather_all(center, at_x);
    if (moved_sample < 0) return;
    const Eigen::Vector3f offset = probe->sample_at - center;
    for (std::size_t i = 0; i < scratch.size(); ++i) {
      if (scratch.index[i] != static_cast<std::uint32_t>(moved_sample)) continue;
      scratch.gx[i] = offset.x();
      scratch.gy[i] = offset.y();
      scratch.gz[i] = offset.z();
    }
  };
  Eigen::Vector3d gather_center = x.cast<double>();
  gather(x, true);
  auto offset_from_gather = [&](const Eigen::Vector3d& xr) -> Eigen::Vector3f {
    if ((xr - gather_center).norm() + cutoff > gather_radius) {
      gather_center = xr;
      gather(xr.cast<float>(), false);
    }
    return (xr - gather_center).cast<float>();
  };

  // Reference plane H (paper §4.2): weighted least squares with weights centred at x_r, the
  // projection of x onto H, iterated from x_r = x until x_r stops moving. H passes through
  // the weighted mean of the samples; its normal is the weighted covariance's smallest
  // eigenvector.
  //
  // The iteration converges linearly: with noise comparable to h the distance d of x from H
  // shrinks its error by a nearly constant factor q per step (0.6 for noise sigma ~ h), which
  // would take 10-15 planes. After every two plain steps from x_r = x - d0 n, giving d1 and
  // d2, x_r jumps to Aitken's extrapolation d2 + (d2 - d1) q / (1 - q), q = (d2 - d1) /
  // (d1 - d0), when 0 < q < 1 (the factor q / (1 - q) capped at kMaxAitkenFactor). Convergence
  // is only ever declared on a plain step, so the result is the same fixed point: when x_r
  // moved by less than tolerance * h, or when the distance still to go, about move |q| /
  // (1 - |q|) for a contraction |q| < 1/2 seen on the last two plain steps in a row, is below
  // it (with small noise q is a few hundredths, and the second plane is already as close as
  // the third would confirm).
  const Eigen::Vector3d xd = x.cast<double>();
  Eigen::Vector3d xr = xd;
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
  bool converged = false;
  // Where the weights in the scratch buffers are centred, and how many samples they hold.
  Eigen::Vector3d weighed_at = xr;
  Eigen::Vector3f weighed_offset = Eigen::Vector3f::Zero();  // from the gather centre
  int weighed_samples = 0;
  double weighed_total = 0.0;
  double history[3] = {0.0, 0.0, 0.0};  // d of the last plain steps, from the last jump
  double last_eigenvalue = 0.0;         // the last plane's smallest covariance eigenvalue (0: none)
  int plain_steps = 0;
  // |q| of the last two plain steps in a row when below 1: the iteration's contraction, from
  // which the remaining distance to the fixed point is estimated (1: not known).
  double contraction = 1.0;
  bool reweigh = false;  // converged by that estimate, x_r moved on from the last weighing
  // The last kCycleMemory planes: where their weights were centred, their projection of x and
  // their normal (slot iteration % kCycleMemory).
  std::array<Eigen::Vector3d, kCycleMemory> centred_at, projected, plane_normal;
  for (int iteration = 1; iteration <= options.max_iterations; ++iteration) {
    const Eigen::Vector3f o = offset_from_gather(xr);
    const PlaneMoments m = WeighPass(o, cutoff2, neg_inv_h2, &scratch);
    const int samples = m.samples;
    weighed_at = xr;
    weighed_offset = o;
    weighed_samples = samples;
    result.iterations = iteration;
    result.samples = samples;
    if (samples < 3) return result;
    const double total = m.w;
    weighed_total = total;
    if (!(total > 0.0)) return result;
    // The weighted covariance about the weighted mean, by reciprocals (one division each for
    // the weight sum and the scale).
    const double inv_total = 1.0 / total;
    const Eigen::Vector3d mean = Eigen::Vector3d(m.x, m.y, m.z) * inv_total;
    const double cxx = m.xx * inv_total - mean.x() * mean.x();
    const double cxy = m.xy * inv_total - mean.x() * mean.y();
    const double cxz = m.xz * inv_total - mean.x() * mean.z();
    const double cyy = m.yy * inv_total - mean.y() * mean.y();
    const double cyz = m.yz * inv_total - mean.y() * mean.z();
    const double czz = m.zz * inv_total - mean.z() * mean.z();
    const double scale = std::max(
        {std::abs(cxx), std::abs(cxy), std::abs(cxz), std::abs(cyy), std::abs(cyz), std::abs(czz)});
    if (!(scale > kCoincidentSpread * h * h) || !std::isfinite(scale)) return result;
    const double inv_scale = 1.0 / scale;
    Eigen::Matrix3d scaled;
    scaled << cxx * inv_scale, cxy * inv_scale, cxz * inv_scale,  //
        cxy * inv_scale, cyy * inv_scale, cyz * inv_scale,        //
        cxz * inv_scale, cyz * inv_scale, czz * inv_scale;
    Eigen::Vector3d smallest;
    double root = 0.0;
    const double guess = last_eigenvalue > 0.0 ? last_eigenvalue / scale : 0.0;
    last_eigenvalue = 0.0;
    if (SmallestEigenvector(scaled, guess, &smallest, &root)) {
      last_eigenvalue = root * scale;
      normal = CanonicalSign(smallest);
    } else {
      const PlaneFit plane =
          PlaneOfScaledCovariance(mean, scaled, scale, kFloatMomentsCollinearRatio);
      if (plane.dimension < 2) return result;  // collinear: no plane
      normal = plane.normal;
    }
    if (!normal.allFinite()) return result;
    const Eigen::Vector3d centroid = xr + mean;
    const double d = normal.dot(xd - centroid);
    const Eigen::Vector3d next = xd - d * normal;
    const double move = (next - xr).norm();
    const int slot = iteration % kCycleMemory;
    centred_at[slot] = xr;
    projected[slot] = next;
    plane_normal[slot] = normal;
    xr = next;
    if (plain_steps >= 1) {
      const double previous_step = history[plain_steps] - history[plain_steps - 1];
      const double q = previous_step != 0.0 ? (d - history[plain_steps]) / previous_step : 1.0;
      if (std::abs(q) < 1.0) contraction = std::abs(q);
    }
    // Converged: x_r moved by less than tolerance * h, or the distance still to go, about
    // move * |q| / (1 - |q|) for a contraction |q| < 1/2, is below it.
    const double tolerance = tolerance_h * h;
    if (move < tolerance ||
        (contraction < 0.5 && move * contraction < tolerance * (1.0 - contraction))) {
      converged = true;
      reweigh = !(move < tolerance);
      break;
    }
    // A cycle (see MlsOptions::stop_cycles): the planes would repeat until the cap, which ends
    // on plane max_iterations, i.e. on this plane or the one before by parity.
    if (options.stop_cycles && InTwoCycle(centred_at, iteration, tolerance_h * h)) {
      const int last = (iteration - (options.max_iterations - iteration) % 2) % kCycleMemory;
      xr = projected[last];
      normal = plane_normal[last];
      break;
    }
    history[++plain_steps] = d;
    if (plain_steps == 2) {
      const double step1 = history[1] - history[0];
      const double step2 = history[2] - history[1];
      const double q = step1 != 0.0 ? step2 / step1 : 0.0;
      if (q > -1.0 && q < 1.0) {
        const double jump = history[2] + step2 * std::min(q / (1.0 - q), kMaxAitkenFactor);
        xr = xd - jump * normal;
        history[0] = jump;
      } else {
        history[0] = history[2];
      }
      plain_steps = 0;
    }
  }

  // Tangent frame of H.
  int least = 0;
  for (int i = 1; i < 3; ++i) {
    if (std::abs(normal[i]) < std::abs(normal[least])) least = i;
  }
  const Eigen::Vector3d axis = Eigen::Vector3d::Unit(least);
  const Eigen::Vector3d eu = (axis - axis.dot(normal) * normal).normalized();
  const Eigen::Vector3d ev = normal.cross(eu);

  // The weighted moments of the polynomial fit over (u, v) / h and the weighted mean sample
  // normal (orientation only). Converged by its step, x_r moved by less than tolerance * h
  // since the last weighing: those weights are reused (the fit's offsets are taken from the
  // final x_r), which shifts the weight centre by at most tolerance * h and saves a pass.
  // Otherwise (converged by the estimate, or not converged) the samples are weighed again at
  // the final x_r.
  int samples = weighed_samples;
  double total = weighed_total;
  if (!converged || reweigh) {
    const Eigen::Vector3f o = offset_from_gather(xr);
    const PlaneMoments m = WeighPass(o, cutoff2, neg_inv_h2, &scratch);
    samples = m.samples;
    total = samples > 0 ? static_cast<double>(m.w) : 0.0;
    weighed_at = xr;
    weighed_offset = o;
  }
  const Eigen::Vector3d shift = xr - weighed_at;  // final x_r relative to the weight centre
  result.samples = samples;
  if (samples < 3 || !(total > 0.0)) {
    // The final x_r moved away from every sample (a far-off x): keep x.
    result.position = x;
    result.normal = hint_unit;
    return result;
  }
  Eigen::Vector3d reference = hint_unit.cast<double>();
  if (reference.squaredNorm() == 0.0 && !normals.empty()) {
    Eigen::Vector3d normal_sum = Eigen::Vector3d::Zero();
    for (std::size_t i = 0; i < scratch.size(); ++i) {
      if (scratch.w[i] > 0.0f)
        normal_sum += scratch.w[i] * normals[scratch.index[i]].cast<double>();
    }
    if (normal_sum.allFinite()) reference = normal_sum;
  }
  auto orient = [&](Eigen::Vector3d n) {
    if (reference.squaredNorm() > 0.0 && n.dot(reference) < 0.0) n = -n;
    return n;
  };

  // x's height above the plane (x_r is its foot on it).
  const double x_height = (xd - xr).dot(normal);
  // Plane result (degree 1, or the fallback of degree 2).
  auto plane_result = [&](MlsOutcome outcome) {
    result.position = xr.cast<float>();
    result.normal = orient(normal).cast<float>();
    result.outcome = outcome;
    if (fit != nullptr) fit->residual = x_height;
    return result;
  };
  if (options.degree == 1) {
    return plane_result(converged ? MlsOutcome::kProjected : MlsOutcome::kNotConverged);
  }
  if (samples < 6) return plane_result(MlsOutcome::kPlaneFallback);

  // Plane coordinates (u, v) / h and heights f of the samples, and their moments.
  const Eigen::Vector3f euh = (eu / h).cast<float>();
  const Eigen::Vector3f evh = (ev / h).cast<float>();
  const Eigen::Vector3f nf = normal.cast<float>();
  const float u0 = static_cast<float>(shift.dot(eu) / h);
  const float v0 = static_cast<float>(shift.dot(ev) / h);
  const float f0 = static_cast<float>(shift.dot(normal));
  double mom[15];
  double fmom[6];
  double spread[2] = {0.0, 0.0};
  if (options.shrink || fit != nullptr) {
    PolynomialPass<true>(weighed_offset, euh, evh, nf, u0, v0, f0, scratch, mom, fmom, spread);
  } else {
    PolynomialPass<false>(weighed_offset, euh, evh, nf, u0, v0, f0, scratch, mom, fmom, spread);
  }

  // Moments sum w u^a v^b (a + b <= 4) and sum w f u^a v^b (a + b <= 2).
  const double m_u = mom[1], m_v = mom[2];
  const double m_uu = mom[3], m_uv = mom[4], m_vv = mom[5];

  // One-sided neighbourhood: the origin is far from the weighted (u, v) distribution.
  const Eigen::Vector2d uv_mean = Eigen::Vector2d(m_u, m_v) / total;
  Eigen::Matrix2d uv_cov;
  uv_cov << m_uu, m_uv, m_uv, m_vv;
  uv_cov = uv_cov / total - uv_mean * uv_mean.transpose();
  if (!(uv_cov.determinant() > 0.0)) return plane_result(MlsOutcome::kPlaneFallback);
  const double mahalanobis2 = uv_mean.dot(uv_cov.inverse() * uv_mean);
  if (!(mahalanobis2 <= kOneSidedSigma * kOneSidedSigma)) {
    return plane_result(MlsOutcome::kPlaneFallback);
  }

  const double m_uuu = mom[6], m_uuv = mom[7];
  const double m_uvv = mom[8], m_vvv = mom[9];
  const double m_u4 = mom[10];
  const double m_u3v = mom[11];
  const double m_u2v2 = mom[12];
  const double m_uv3 = mom[13];
  const double m_v4 = mom[14];
  // Normal equations of g(u, v) = c0 + c1 u + c2 v + c3 u^2 + c4 u v + c5 v^2.
  const double a[6][6] = {
      {total, m_u, m_v, m_uu, m_uv, m_vv},        {m_u, m_uu, m_uv, m_uuu, m_uuv, m_uvv},
      {m_v, m_uv, m_vv, m_uuv, m_uvv, m_vvv},     {m_uu, m_uuu, m_uuv, m_u4, m_u3v, m_u2v2},
      {m_uv, m_uuv, m_uvv, m_u3v, m_u2v2, m_uv3}, {m_vv, m_uvv, m_vvv, m_u2v2, m_uv3, m_v4}};
  double coeff[6];
  NestedPlane plane;
  if (!SolveNormalEquations(a, fmom, coeff, options.shrink || fit != nullptr ? &plane : nullptr)) {
    return plane_result(MlsOutcome::kPlaneFallback);
  }
  if (fit != nullptr) fit->noise2 = FitNoiseVariance(total, spread, fmom, coeff);
  if (options.shrink) ShrinkTowardsPlane(total, spread, fmom, plane, coeff);
  if (fit != nullptr) fit->residual = x_height - coeff[0];

  // x projected onto the polynomial: x_r + g(0, 0) n; the normal from the gradient of g.
  const double inv_h = 1.0 / h;
  const Eigen::Vector3d position = xr + coeff[0] * normal;
  const Eigen::Vector3d gradient_normal =
      (normal - (coeff[1] * inv_h) * eu - (coeff[2] * inv_h) * ev).normalized();
  if (!position.allFinite() || !gradient_normal.allFinite()) {
    return plane_result(MlsOutcome::kPlaneFallback);
  }
  result.position = position.cast<float>();
  result.normal = orient(gradient_normal).cast<float>();
  result.outcome = converged ? MlsOutcome::kProjected : MlsOutcome::kNotConverged;
  return result;
}

}  // namespace scanclean
