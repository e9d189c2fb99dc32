#include "server/core/row_fit.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <cfloat>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>

#include "server/core/plane_fit.h"
#include "server/core/simd.h"

namespace scanclean::row_fit {
namespace {

// A compare-exchange of a sorting network: positions a < b get the min and the max of their
// values; a pruned network writes only the outputs read afterwards.
struct CompareExchange {
  std::uint8_t a, b;
  bool min_used = true, max_used = true;
};

// Applies `network` to `v` (NaN-free values) without a branch: unrolled, the flags are
// constants.
template <std::size_t N>
inline void ApplyNetwork(const std::array<CompareExchange, N>& network, double* v) {
#pragma GCC unroll 64
  for (std::size_t c = 0; c < N; ++c) {
    const double a = v[network[c].a];
    const double b = v[network[c].b];
    if (network[c].min_used) v[network[c].a] = std::min(a, b);
    if (network[c].max_used) v[network[c].b] = std::max(a, b);
  }
}

// Batcher's odd-even merge sorting network on 16 inputs (63 compare-exchanges), built at
// compile time from the iterative formulation.
template <typename Visit>
constexpr void ForEachComparator16(Visit&& visit) {
  for (int p = 1; p < 16; p <<= 1) {
    for (int k = p; k >= 1; k >>= 1) {
      for (int j = k % p; j + k < 16; j += 2 * k) {
        for (int i = 0; i < std::min(k, 16 - j - k); ++i) {
          if ((i + j) / (2 * p) == (i + j + k) / (2 * p)) visit(i + j, i + j + k);
        }
      }
    }
  }
}
constexpr int kNetwork16Size = [] {
  int count = 0;
  ForEachComparator16([&](int, int) { ++count; });
  return count;
}();
constexpr std::array<CompareExchange, kNetwork16Size> kNetwork16 = [] {
  std::array<CompareExchange, kNetwork16Size> out{};
  int c = 0;
  ForEachComparator16([&](int a, int b) {
    out[c++] = CompareExchange{static_cast<std::uint8_t>(a), static_cast<std::uint8_t>(b)};
  });
  return out;
}();

// Sorts 16 NaN-free values ascending without a branch.
inline void SortNetwork16(double* v) { ApplyNetwork(kNetwork16, v); }

// The comparators of kNetwork16 that its two middle outputs (positions 7 and 8, the median of
// 16) depend on, in network order, each with whether its min and its max output are read
// afterwards: found by walking the network backwards from those two outputs (53 of the 63,
// several of them keeping only their min or only their max).
template <typename Visit>
constexpr void ForEachMiddleComparatorReversed(Visit&& visit) {
  std::array<bool, 16> needed{};
  needed[7] = needed[8] = true;
  for (int c = kNetwork16Size - 1; c >= 0; --c) {
    const CompareExchange x = kNetwork16[c];
    if (!needed[x.a] && !needed[x.b]) continue;
    visit(CompareExchange{x.a, x.b, needed[x.a], needed[x.b]});
    needed[x.a] = needed[x.b] = true;
  }
}
constexpr int kMiddle16Size = [] {
  int count = 0;
  ForEachMiddleComparatorReversed([&](CompareExchange) { ++count; });
  return count;
}();
constexpr std::array<CompareExchange, kMiddle16Size> kMiddle16 = [] {
  std::array<CompareExchange, kMiddle16Size> out{};
  int c = kMiddle16Size;
  ForEachMiddleComparatorReversed([&](CompareExchange x) { out[--c] = x; });
  return out;
}();

// The median of 16 NaN-free values (the mean of the 8th and 9th smallest), by the part of
// SortNetwork16 that places those two; reorders `v`.
inline double MedianNetwork16(double* v) {
  ApplyNetwork(kMiddle16, v);
  return 0.5 * (v[8] + v[7]);
}

// ---------------------------------------------------------------------------------------------
// The fixed-size kernel of TryFitRowRobustFast.
//
// Why it is faster than FitPlane / FitPlaneWeighted: those read the points through a callback
// that tests every point and weight (finite? positive?), keep each sum in one dependency
// chain, and solve the 3x3 eigenproblem completely (Eigen's closed form: atan2, cos and sin for
// the three eigenvalues, then three eigenvectors). A row here is checked once, stored as three
// coordinate arrays padded with weight-0 points to a fixed length, summed in two independent
// lanes (one SSE2 register per sum), and only the smallest eigenpair is computed, without
// trigonometry, starting from the previous pass's normal. Which passes it takes is decided by
// margins far from FitPlane's thresholds, so that on every row it takes FitPlane would give
// dimension 2 through its closed-form solver every time, and the results differ by rounding.

// Two doubles, one SSE2 register: the lanes of the partial sums (GCC vector extension).
using D2 = double __attribute__((vector_size(16)));
constexpr std::size_t kLanes = 2;
inline D2 Load2(const double* p) {
  D2 v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
inline void Store2(double* p, D2 v) { std::memcpy(p, &v, sizeof v); }
// The lanes' sum, in a fixed order.
inline double Sum2(D2 v) { return v[0] + v[1]; }

// A pass is taken when (lambda_1 - lambda_0) (lambda_2 - lambda_0) > kFastGapRatio trace^2,
// which makes the gap lambda_1 - lambda_0 at least kFastGapRatio of the largest eigenvalue
// (FitPlane switches to its iterative solver when lambda_1 < 1e-5 lambda_2 and calls a set
// collinear below 1e-10); the normal's rounding error is then at most about
// 1e-16 / kFastGapRatio.
constexpr double kFastGapRatio = 1e-4;
// A pass is taken when the largest eigenvalue is above this fraction of the mean squared
// coordinate (FitPlane's coincidence threshold is 1e-24).
constexpr double kFastSpreadRatio = 1e-20;
// Halley steps on the characteristic polynomial: stop when a step is below kRootTolerance of
// the scaled matrix (the error after it is then about its cube over the gap squared: below
// rounding unless the gap is small, and then the eigen-residual check declines the pass), give
// up after kRootMaxSteps (from 0 noisy planar rows take 3-4 steps, from the previous pass's
// normal 1-2).
constexpr double kRootTolerance = 1e-6;
constexpr int kRootMaxSteps = 40;
// The normal n is accepted when |A n - (n'An) n| is below this, relative to the scaled matrix:
// by the Davis-Kahan bound its angle to the true eigenvector is then below
// kEigenResidualBound / kFastGapRatio = 1e-9 (typically the residual is about 1e-16).
constexpr double kEigenResidualBound = 1e-13;

// A row of at most N points as coordinate arrays; entries past the row are 0.
template <std::size_t N>
struct RowArrays {
  static_assert(N % kLanes == 0);
  alignas(16) std::array<double, N> x{}, y{}, z{};
};

// The plane of one pass: centroid and unit normal (canonical sign, as PlaneFit's).
struct KernelPlane {
  Eigen::Vector3d centroid;
  Eigen::Vector3d normal;
};

// The weighted least-squares plane of `row` (weights `w`, 0 past the row), or false when the
// fit is not well-conditioned planar (see kFastGapRatio, kFastSpreadRatio): the generic path
// then decides. `guess`, when not null, is a unit vector near the normal (the previous pass's),
// where the eigenvalue search starts.
template <std::size_t N>
bool FitKernel(const RowArrays<N>& row, const std::array<double, N>& w,
               const Eigen::Vector3d* guess, KernelPlane* plane) {
  // First pass: total weight, centroid, mean squared norm.
  D2 st{}, sx{}, sy{}, sz{}, sn{};
  for (std::size_t j = 0; j < N; j += kLanes) {
    const D2 wj = Load2(&w[j]), x = Load2(&row.x[j]), y = Load2(&row.y[j]), z = Load2(&row.z[j]);
    st += wj;
    sx += wj * x;
    sy += wj * y;
    sz += wj * z;
    sn += wj * (x * x + y * y + z * z);
  }
  const double total = Sum2(st);
  if (!(total > 0.0)) return false;
  const double inv_total = 1.0 / total;
  const double cx = Sum2(sx) * inv_total, cy = Sum2(sy) * inv_total, cz = Sum2(sz) * inv_total;
  // Second pass: covariance about the centroid (times the total weight).
  D2 sxx{}, sxy{}, sxz{}, syy{}, syz{}, szz{};
  for (std::size_t j = 0; j < N; j += kLanes) {
    const D2 wj = Load2(&w[j]);
    const D2 dx = Load2(&row.x[j]) - cx, dy = Load2(&row.y[j]) - cy, dz = Load2(&row.z[j]) - cz;
    const D2 wx = wj * dx, wy = wj * dy;
    sxx += wx * dx;
    sxy += wx * dy;
    sxz += wx * dz;
    syy += wy * dy;
    syz += wy * dz;
    szz += wj * dz * dz;
  }
  double a00 = Sum2(sxx), a01 = Sum2(sxy), a02 = Sum2(sxz);
  double a11 = Sum2(syy), a12 = Sum2(syz), a22 = Sum2(szz);
  // Scaled to a largest coefficient of 1 (the total weight cancels); then the largest
  // eigenvalue is in [1, 3].
  const double scale = std::max(
      {std::abs(a00), std::abs(a01), std::abs(a02), std::abs(a11), std::abs(a12), std::abs(a22)});
  if (!(scale > 0.0) || !std::isfinite(scale)) return false;
  const double inv_scale = 1.0 / scale;
  a00 *= inv_scale, a01 *= inv_scale, a02 *= inv_scale;
  a11 *= inv_scale, a12 *= inv_scale, a22 *= inv_scale;

  // The smallest eigenvalue: Halley's method on f(lambda) = det(lambda I - A) = lambda^3 -
  // c2 lambda^2 + c1 lambda - c0, from 0 or from the Rayleigh quotient of `guess`. Below the
  // mean eigenvalue c2 / 3 the cubic is concave, increasing from -inf up to its local maximum
  // between lambda_0 and lambda_1, so from 0 (at or by rounding just above lambda_0, A being
  // positive semi-definite) or from a Rayleigh quotient close to lambda_0 the iterates close in
  // on lambda_0; a root found anywhere else fails the checks after the loop. A step whose
  // Halley correction factor would exceed 2 (far from the root) is a plain Newton step.
  const double m12 = a11 * a22 - a12 * a12;
  const double c2 = a00 + a11 + a22;
  const double c1 = m12 + (a00 * a11 - a01 * a01) + (a00 * a22 - a02 * a02);
  const double c0 = a00 * m12 - a01 * (a01 * a22 - a12 * a02) + a02 * (a01 * a12 - a11 * a02);
  double lambda = 0.0;
  if (guess != nullptr) {
    const Eigen::Vector3d& g = *guess;
    const double rayleigh = a00 * g[0] * g[0] + a11 * g[1] * g[1] + a22 * g[2] * g[2] +
                            2.0 * (a01 * g[0] * g[1] + a02 * g[0] * g[2] + a12 * g[1] * g[2]);
    if (rayleigh < c2 / 3.0) lambda = rayleigh;
  }
  bool converged = false;
  for (int step = 0; step < kRootMaxSteps; ++step) {
    const double f = ((lambda - c2) * lambda + c1) * lambda - c0;
    const double df = (3.0 * lambda - 2.0 * c2) * lambda + c1;
    const double ddf = 6.0 * lambda - 2.0 * c2;
    if (!(df > 0.0)) return false;
    const double fddf = f * ddf, df2 = df * df;
    const double delta = fddf < df2 ? 2.0 * f * df / (2.0 * df2 - fddf) : f / df;
    lambda -= delta;
    if (std::abs(delta) <= kRootTolerance) {
      converged = true;
      break;
    }
  }
  if (!converged) return false;
  // lambda is lambda_0 when it lies below the mean eigenvalue (lambda_2 does not) and f is
  // increasing there (at lambda_1 it is not). f'(lambda_0) = (lambda_1 - lambda_0)
  // (lambda_2 - lambda_0) <= (lambda_1 - lambda_0) c2 and lambda_2 <= c2 bound the gap.
  const double slope = (3.0 * lambda - 2.0 * c2) * lambda + c1;
  if (!(lambda < c2 / 3.0) || !(slope > kFastGapRatio * c2 * c2)) return false;
  // Spread: lambda_2 >= c2 / 3, against the mean squared coordinate (in the unscaled units).
  if (!(c2 * scale > 3.0 * kFastSpreadRatio * Sum2(sn))) return false;

  // The normal: A - lambda I has rank 2 and its rows are orthogonal to the eigenvector, so the
  // largest cross product of two rows is the best conditioned multiple of it.
  const Eigen::Vector3d r0(a00 - lambda, a01, a02);
  const Eigen::Vector3d r1(a01, a11 - lambda, a12);
  const Eigen::Vector3d r2(a02, a12, a22 - lambda);
  const Eigen::Vector3d k01 = r0.cross(r1), k02 = r0.cross(r2), k12 = r1.cross(r2);
  const double n01 = k01.squaredNorm(), n02 = k02.squaredNorm(), n12 = k12.squaredNorm();
  Eigen::Vector3d n = k01;
  double nn = n01;
  if (n02 > nn) n = k02, nn = n02;
  if (n12 > nn) n = k12, nn = n12;
  if (!(nn > 0.0)) return false;
  n /= std::sqrt(nn);
  // Check: the eigen-residual of n.
  const Eigen::Vector3d an(a00 * n[0] + a01 * n[1] + a02 * n[2],
                           a01 * n[0] + a11 * n[1] + a12 * n[2],
                           a02 * n[0] + a12 * n[1] + a22 * n[2]);
  const Eigen::Vector3d residual = an - n.dot(an) * n;
  if (!(residual.squaredNorm() <= kEigenResidualBound * kEigenResidualBound)) return false;
  plane->centroid = Eigen::Vector3d(cx, cy, cz);
  plane->normal = CanonicalSign(n);  // PlaneFit's sign
  return true;
}

// |n . (q - c)| for every entry of `row` (entries past the row included), rounding counted 0.
template <std::size_t N>
void Residuals(const RowArrays<N>& row, const KernelPlane& plane, double tol,
               std::array<double, N>* r) {
  const double nx = plane.normal[0], ny = plane.normal[1], nz = plane.normal[2];
  const double cx = plane.centroid[0], cy = plane.centroid[1], cz = plane.centroid[2];
  for (std::size_t j = 0; j < N; j += kLanes) {
    D2 v =
        nx * (Load2(&row.x[j]) - cx) + ny * (Load2(&row.y[j]) - cy) + nz * (Load2(&row.z[j]) - cz);
    v = v < 0.0 ? -v : v;
    Store2(&(*r)[j], v <= tol ? D2{} : v);
  }
}

// The median of the first `count` (1..N) entries of `v`, all finite: MedianInPlace's answer
// without its copies and NaN checks (a sorting network on the entries padded with +inf).
template <std::size_t N>
double MedianOfFinite(const std::array<double, N>& v, std::size_t count) {
  if constexpr (N > 16) {
    if (count > 16) {
      std::array<double, N> copy = v;
      return MedianInPlace(std::span<double>(copy.data(), count));
    }
  }
  std::array<double, 16> s;
  for (std::size_t i = 0; i < 16; ++i) {
    s[i] = i < count ? v[i] : std::numeric_limits<double>::infinity();
  }
  if (count == 16) return MedianNetwork16(s.data());
  SortNetwork16(s.data());
  const std::size_t mid = count / 2;
  return count % 2 == 0 ? 0.5 * (s[mid] + s[mid - 1]) : s[mid];
}

template <std::size_t N>
bool FitFast(std::span<const Eigen::Vector3d> local, double tol, RobustRowFit* out) {
  const std::size_t count = local.size();
  RowArrays<N> row;
  bool finite = true;
  for (std::size_t j = 0; j < count; ++j) {
    row.x[j] = local[j][0];
    row.y[j] = local[j][1];
    row.z[j] = local[j][2];
    finite &= std::isfinite(row.x[j]) & std::isfinite(row.y[j]) & std::isfinite(row.z[j]);
  }
  if (!finite) return false;
  std::array<double, N> weights{}, residuals;
  std::fill_n(weights.begin(), count, 1.0);
  KernelPlane plane;
  if (!FitKernel(row, weights, nullptr, &plane)) return false;
  Residuals(row, plane, tol, &residuals);
  for (int pass = 0; pass < kRobustFitPasses; ++pass) {
    const double limit = kBiweightC * std::max(kMadToSigma * MedianOfFinite(residuals, count), tol);
    // (1 - u^2)^2 for u = r / limit < 1, else 0, without a branch.
    const double inv_limit = 1.0 / limit;
    for (std::size_t j = 0; j < count; ++j) {
      const double u = std::min(residuals[j] * inv_limit, 1.0);
      const double t = 1.0 - u * u;
      weights[j] = t * t;
    }
    // A pass FitPlaneWeighted might find degenerate: the generic path answers for the row.
    const Eigen::Vector3d previous = plane.normal;
    if (!FitKernel(row, weights, &previous, &plane)) return false;
    Residuals(row, plane, tol, &residuals);
  }
  const double d = std::abs(plane.normal.dot(plane.centroid));
  out->d = d <= tol ? 0.0 : d;
  out->noise = kMeanAbsDeviation / kHalfNormalMedian * MedianOfFinite(residuals, count);
  out->hull.centroid = plane.centroid;
  out->hull.axis = plane.normal;
  out->hull.dimension = 2;
  return true;
}

// ---------------------------------------------------------------------------------------------
// Several rows at once: FitFast<16> with each row in one lane of L-wide double vectors (four
// with AVX2, eight with AVX-512). Every lane performs exactly the scalar kernel's operations in
// the same order (the two partial sums of its SSE2 lanes kept as an even and an odd
// accumulator; no fused multiply-adds), so each row's result is the same to the bit, whichever
// rows share the call and whatever the width.

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define SCANCLEAN_ROW_FIT_WIDE 1

// The vector and lane-mask types of L lanes (GCC vector extensions). The kernel below is
// written once over them, always inlined into the two entry points that compile it for AVX2
// and for AVX-512.
template <std::size_t L>
struct Lanes;
template <>
struct Lanes<4> {
  using V = double __attribute__((vector_size(32)));
  using M = std::int64_t __attribute__((vector_size(32)));
};
template <>
struct Lanes<8> {
  using V = double __attribute__((vector_size(64)));
  using M = std::int64_t __attribute__((vector_size(64)));
};
// The kernel must give the scalar fit's bits at every width, so no multiply and add may fuse
// into a fused multiply-add where the target has FMA: this file is built with
// -ffp-contract=off (server/core/CMakeLists.txt), for GCC and Clang alike.
// Every helper below is always inlined into an entry point compiled for its vector width, so
// no vector ever crosses a call: GCC's notes on the vector ABI of a non-inlined call do not
// apply. (They come at the end of the file, where the templates are instantiated, so the
// note stays off to the end.)
#pragma GCC diagnostic ignored "-Wpsabi"

template <typename V>
[[gnu::always_inline]] inline V Splat(double v) {
  return V{} + v;
}
template <typename M, typename V>
[[gnu::always_inline]] inline V Select(M m, V a, V b) {
  return m ? a : b;
}
// std::min and std::max of the scalar kernel, lane by lane (the same operand on ties).
template <typename V>
[[gnu::always_inline]] inline V MinL(V a, V b) {
  return b < a ? b : a;
}
template <typename V>
[[gnu::always_inline]] inline V MaxL(V a, V b) {
  return a < b ? b : a;
}
template <typename V>
[[gnu::always_inline]] inline V AbsL(V v) {
  return v < 0.0 ? -v : v;
}
template <typename V>
[[gnu::always_inline]] inline auto FiniteL(V v) {
  return (v - v) == 0.0;
}
template <std::size_t L, typename M>
[[gnu::always_inline]] inline bool AnyL(M m) {
  std::int64_t any = 0;
  for (std::size_t lane = 0; lane < L; ++lane) any |= m[lane];
  return any != 0;
}

// a x b, as Eigen's cross computes it.
template <typename V>
[[gnu::always_inline]] inline void CrossL(V ax, V ay, V az, V bx, V by, V bz, V* x, V* y, V* z) {
  *x = ay * bz - az * by;
  *y = az * bx - ax * bz;
  *z = ax * by - ay * bx;
}

template <std::size_t L>
struct RowsL {
  typename Lanes<L>::V x[16], y[16], z[16];  // point j of each row in its lane (0 past the row)
};
template <std::size_t L>
struct PlaneL {
  typename Lanes<L>::V cx, cy, cz, nx, ny, nz;
};

// FitKernel<16> for the L lanes; lanes it declines get their bit cleared in `ok`.
template <std::size_t L, typename V = typename Lanes<L>::V, typename M = typename Lanes<L>::M>
[[gnu::always_inline]] inline void FitKernelL(const RowsL<L>& row, const V (&w)[16], bool guessed,
                                              PlaneL<L>* plane, M* ok) {
  V st[2] = {}, sx[2] = {}, sy[2] = {}, sz[2] = {}, sn[2] = {};
  for (std::size_t j = 0; j < 16; ++j) {
    const std::size_t l = j & 1;
    const V wj = w[j], x = row.x[j], y = row.y[j], z = row.z[j];
    st[l] += wj;
    sx[l] += wj * x;
    sy[l] += wj * y;
    sz[l] += wj * z;
    sn[l] += wj * (x * x + y * y + z * z);
  }
  const V total = st[0] + st[1];
  *ok &= total > 0.0;
  const V inv_total = 1.0 / total;
  const V cx = (sx[0] + sx[1]) * inv_total, cy = (sy[0] + sy[1]) * inv_total,
          cz = (sz[0] + sz[1]) * inv_total;
  V sxx[2] = {}, sxy[2] = {}, sxz[2] = {}, syy[2] = {}, syz[2] = {}, szz[2] = {};
  for (std::size_t j = 0; j < 16; ++j) {
    const std::size_t l = j & 1;
    const V wj = w[j];
    const V dx = row.x[j] - cx, dy = row.y[j] - cy, dz = row.z[j] - cz;
    const V wx = wj * dx, wy = wj * dy;
    sxx[l] += wx * dx;
    sxy[l] += wx * dy;
    sxz[l] += wx * dz;
    syy[l] += wy * dy;
    syz[l] += wy * dz;
    szz[l] += wj * dz * dz;
  }
  V a00 = sxx[0] + sxx[1], a01 = sxy[0] + sxy[1], a02 = sxz[0] + sxz[1];
  V a11 = syy[0] + syy[1], a12 = syz[0] + syz[1], a22 = szz[0] + szz[1];
  *ok &= FiniteL(a00) & FiniteL(a01) & FiniteL(a02) & FiniteL(a11) & FiniteL(a12) & FiniteL(a22);
  const V scale = MaxL(
      MaxL(MaxL(MaxL(MaxL(AbsL(a00), AbsL(a01)), AbsL(a02)), AbsL(a11)), AbsL(a12)), AbsL(a22));
  *ok &= (scale > 0.0) & FiniteL(scale);
  const V inv_scale = 1.0 / scale;
  a00 *= inv_scale, a01 *= inv_scale, a02 *= inv_scale;
  a11 *= inv_scale, a12 *= inv_scale, a22 *= inv_scale;

  const V m12 = a11 * a22 - a12 * a12;
  const V c2 = a00 + a11 + a22;
  const V c1 = m12 + (a00 * a11 - a01 * a01) + (a00 * a22 - a02 * a02);
  const V c0 = a00 * m12 - a01 * (a01 * a22 - a12 * a02) + a02 * (a01 * a12 - a11 * a02);
  V lambda = V{};
  if (guessed) {
    const V g0 = plane->nx, g1 = plane->ny, g2 = plane->nz;
    const V rayleigh = a00 * g0 * g0 + a11 * g1 * g1 + a22 * g2 * g2 +
                       2.0 * (a01 * g0 * g1 + a02 * g0 * g2 + a12 * g1 * g2);
    lambda = Select(rayleigh < c2 / 3.0, rayleigh, lambda);
  }
  M active = *ok;
  M converged = {};
  for (int step = 0; step < kRootMaxSteps && AnyL<L>(active); ++step) {
    const V f = ((lambda - c2) * lambda + c1) * lambda - c0;
    const V df = (3.0 * lambda - 2.0 * c2) * lambda + c1;
    const V ddf = 6.0 * lambda - 2.0 * c2;
    const M failed = active & ~(df > 0.0);
    *ok &= ~failed;
    active &= ~failed;
    const V fddf = f * ddf, df2 = df * df;
    const V delta = Select(fddf < df2, 2.0 * f * df / (2.0 * df2 - fddf), f / df);
    lambda = Select(active, lambda - delta, lambda);
    const M done = active & (AbsL(delta) <= kRootTolerance);
    converged |= done;
    active &= ~done;
  }
  *ok &= converged;
  const V slope = (3.0 * lambda - 2.0 * c2) * lambda + c1;
  *ok &= (lambda < c2 / 3.0) & (slope > kFastGapRatio * c2 * c2);
  *ok &= c2 * scale > 3.0 * kFastSpreadRatio * (sn[0] + sn[1]);

  // r0 = (a00 - l, a01, a02), r1 = (a01, a11 - l, a12), r2 = (a02, a12, a22 - l); their cross
  // products as Eigen's cross computes them.
  const V r00 = a00 - lambda, r11 = a11 - lambda, r22 = a22 - lambda;
  V k01x, k01y, k01z, k02x, k02y, k02z, k12x, k12y, k12z;
  CrossL(r00, a01, a02, a01, r11, a12, &k01x, &k01y, &k01z);
  CrossL(r00, a01, a02, a02, a12, r22, &k02x, &k02y, &k02z);
  CrossL(a01, r11, a12, a02, a12, r22, &k12x, &k12y, &k12z);
  const V n01 = k01x * k01x + k01y * k01y + k01z * k01z;
  const V n02 = k02x * k02x + k02y * k02y + k02z * k02z;
  const V n12 = k12x * k12x + k12y * k12y + k12z * k12z;
  V nx = k01x, ny = k01y, nz = k01z, nn = n01;
  M take = n02 > nn;
  nx = Select(take, k02x, nx), ny = Select(take, k02y, ny), nz = Select(take, k02z, nz);
  nn = Select(take, n02, nn);
  take = n12 > nn;
  nx = Select(take, k12x, nx), ny = Select(take, k12y, ny), nz = Select(take, k12z, nz);
  nn = Select(take, n12, nn);
  *ok &= nn > 0.0;
  V root;
  for (std::size_t lane = 0; lane < L; ++lane) root[lane] = std::sqrt(nn[lane]);
  nx /= root, ny /= root, nz /= root;
  const V anx = a00 * nx + a01 * ny + a02 * nz;
  const V any = a01 * nx + a11 * ny + a12 * nz;
  const V anz = a02 * nx + a12 * ny + a22 * nz;
  const V dot = nx * anx + ny * any + nz * anz;
  const V ex = anx - dot * nx, ey = any - dot * ny, ez = anz - dot * nz;
  *ok &= ex * ex + ey * ey + ez * ez <= kEigenResidualBound * kEigenResidualBound;
  // PlaneFit's sign (CanonicalSign, lane by lane): the component of largest magnitude
  // positive, the first on ties.
  const V bx = AbsL(nx), by = AbsL(ny), bz = AbsL(nz);
  const M y_first = by > bx;
  const V best = Select(y_first, by, bx);
  const V lead = Select(bz > best, nz, Select(y_first, ny, nx));
  const M flip = lead < 0.0;
  plane->cx = cx, plane->cy = cy, plane->cz = cz;
  plane->nx = Select(flip, -nx, nx);
  plane->ny = Select(flip, -ny, ny);
  plane->nz = Select(flip, -nz, nz);
}

// |n . (q - c)| of every entry (entries past the rows included), rounding counted 0.
template <std::size_t L, typename V = typename Lanes<L>::V>
[[gnu::always_inline]] inline void ResidualsL(const RowsL<L>& row, const PlaneL<L>& p, V tol,
                                              V (&r)[16]) {
  for (std::size_t j = 0; j < 16; ++j) {
    const V v =
        AbsL(p.nx * (row.x[j] - p.cx) + p.ny * (row.y[j] - p.cy) + p.nz * (row.z[j] - p.cz));
    r[j] = Select(v <= tol, V{}, v);
  }
}

// MedianOfFinite for each lane (its first count[lane] entries): the sorting network on all
// sixteen, those past a lane's count set to +inf.
template <std::size_t L, typename V = typename Lanes<L>::V, typename M = typename Lanes<L>::M>
[[gnu::always_inline]] inline V MedianL(const V (&v)[16], const M (&in_row)[16],
                                        const std::size_t (&count)[L]) {
  V s[16];
  const V inf = Splat<V>(std::numeric_limits<double>::infinity());
  for (std::size_t j = 0; j < 16; ++j) s[j] = Select(in_row[j], v[j], inf);
#pragma GCC unroll 64
  for (std::size_t c = 0; c < kNetwork16.size(); ++c) {
    const V a = s[kNetwork16[c].a], b = s[kNetwork16[c].b];
    s[kNetwork16[c].a] = MinL(a, b);
    s[kNetwork16[c].b] = MaxL(a, b);
  }
  V m;
  for (std::size_t lane = 0; lane < L; ++lane) {
    const std::size_t mid = count[lane] / 2;
    m[lane] = count[lane] % 2 == 0 ? 0.5 * (s[mid][lane] + s[mid - 1][lane]) : s[mid][lane];
  }
  return m;
}

// FitFast<16> on rows[0, n) (n <= L, each of 1..16 points); taken[i] tells whether row i was
// answered (the rest go to the generic path, as FitFast's false does).
template <std::size_t L, typename V = typename Lanes<L>::V, typename M = typename Lanes<L>::M>
[[gnu::always_inline]] inline void FitFastL(const std::span<const Eigen::Vector3d>* rows,
                                            const double* tols, std::size_t n, RobustRowFit* out,
                                            bool* taken) {
  RowsL<L> row{};
  std::size_t count[L];
  std::fill_n(count, L, std::size_t{1});
  M ok = M{} == M{};
  V tol = V{};
  for (std::size_t lane = 0; lane < L; ++lane) {
    if (lane >= n) {
      ok[lane] = 0;
      continue;
    }
    const std::span<const Eigen::Vector3d> local = rows[lane];
    count[lane] = local.size();
    tol[lane] = tols[lane];
    bool finite = true;
    for (std::size_t j = 0; j < local.size(); ++j) {
      row.x[j][lane] = local[j][0];
      row.y[j][lane] = local[j][1];
      row.z[j][lane] = local[j][2];
      finite &=
          std::isfinite(local[j][0]) & std::isfinite(local[j][1]) & std::isfinite(local[j][2]);
    }
    if (!finite) ok[lane] = 0;
  }
  M in_row[16];
  V weights[16];
  for (std::size_t j = 0; j < 16; ++j) {
    for (std::size_t lane = 0; lane < L; ++lane) in_row[j][lane] = j < count[lane] ? -1 : 0;
    weights[j] = Select(in_row[j], Splat<V>(1.0), V{});
  }
  PlaneL<L> plane{};
  V residuals[16];
  FitKernelL<L>(row, weights, /*guessed=*/false, &plane, &ok);
  ResidualsL<L>(row, plane, tol, residuals);
  for (int pass = 0; pass < kRobustFitPasses && AnyL<L>(ok); ++pass) {
    const V limit = kBiweightC * MaxL(kMadToSigma * MedianL<L>(residuals, in_row, count), tol);
    const V inv_limit = 1.0 / limit;
    for (std::size_t j = 0; j < 16; ++j) {
      const V u = MinL(residuals[j] * inv_limit, Splat<V>(1.0));
      const V t = 1.0 - u * u;
      weights[j] = Select(in_row[j], t * t, weights[j]);
    }
    FitKernelL<L>(row, weights, /*guessed=*/true, &plane, &ok);
    ResidualsL<L>(row, plane, tol, residuals);
  }
  const V median = MedianL<L>(residuals, in_row, count);
  for (std::size_t lane = 0; lane < n; ++lane) {
    taken[lane] = ok[lane] != 0;
    if (!taken[lane]) continue;
    const Eigen::Vector3d normal(plane.nx[lane], plane.ny[lane], plane.nz[lane]);
    const Eigen::Vector3d centroid(plane.cx[lane], plane.cy[lane], plane.cz[lane]);
    const double d = std::abs(normal.dot(centroid));
    out[lane].d = d <= tols[lane] ? 0.0 : d;
    out[lane].noise = kMeanAbsDeviation / kHalfNormalMedian * median[lane];
    out[lane].hull.centroid = centroid;
    out[lane].hull.axis = normal;
    out[lane].hull.dimension = 2;
  }
}

[[SCANCLEAN_TARGET_AVX2]] void FitFast4(const std::span<const Eigen::Vector3d>* rows,
                                        const double* tols, std::size_t n, RobustRowFit* out,
                                        bool* taken) {
  FitFastL<4>(rows, tols, n, out, taken);
}
[[SCANCLEAN_TARGET_AVX512]] void FitFast8(const std::span<const Eigen::Vector3d>* rows,
                                          const double* tols, std::size_t n, RobustRowFit* out,
                                          bool* taken) {
  FitFastL<8>(rows, tols, n, out, taken);
}

// Rows per call of the vector kernel: 8 at SimdLevel::kAvx512, 4 at kAvx2, else 1 (one by
// one). Set once per process, or by a test.
std::size_t WidestRowLanes() {
  switch (ActiveSimdLevel()) {
    case SimdLevel::kAvx512:
      return 8;
    case SimdLevel::kAvx2:
      return 4;
    case SimdLevel::kBaseline:
      break;
  }
  return 1;
}
std::size_t row_lanes = WidestRowLanes();
#else
std::size_t row_lanes = 1;
#endif

double RoundingTolerance(float magnitude) {
  return kRoundingUlps * FLT_EPSILON * static_cast<double>(magnitude);
}

}  // namespace

// The median of `v` (the mean of the two middle values for an even count); reorders `v`
// unless it holds at most 17 values; 0 when empty.
double MedianInPlace(std::span<double> v) {
  const std::size_t n = v.size();
  const std::size_t mid = n / 2;
  if (n == 0) return 0.0;
  if (n <= 17) {
    // A row's residuals and its neighbours' noise values (k = 16): a sorting network on the
    // first 16, padded with +inf, then the 17th merged by a clamp, picks exactly the values a
    // selection would (nth_element mispredicts most of its comparisons on such short
    // inputs: about 25 times slower). NaNs do not sort: the selection answers for them.
    std::array<double, 16> s;
    bool nan = false;
    const std::size_t head = std::min<std::size_t>(n, 16);
    for (std::size_t i = 0; i < 16; ++i) {
      s[i] = i < head ? v[i] : std::numeric_limits<double>::infinity();
      nan |= std::isnan(s[i]);
    }
    if (n == 17) nan |= std::isnan(v[16]);
    if (!nan) {
      SortNetwork16(s.data());
      if (n == 17) return std::max(s[7], std::min(v[16], s[8]));  // the 9th of 17
      return n % 2 == 0 ? 0.5 * (s[mid] + s[mid - 1]) : s[mid];
    }
  }
  std::nth_element(v.begin(), v.begin() + mid, v.end());
  double m = v[mid];
  if (v.size() % 2 == 0) m = 0.5 * (m + *std::max_element(v.begin(), v.begin() + mid));
  return m;
}

RobustRowFit FitRowRobust(std::span<const Eigen::Vector3d> local, float magnitude) {
  RobustRowFit out;
  if (TryFitRowRobustFast(local, magnitude, &out)) return out;
  return FitRowRobustGeneric(local, magnitude);
}

bool TryFitRowRobustFast(std::span<const Eigen::Vector3d> local, float magnitude,
                         RobustRowFit* out) {
  const std::size_t count = std::min<std::size_t>(local.size(), kMaxRowPoints);
  const double tol = RoundingTolerance(magnitude);
  if (count == 0) return false;
  if (count <= 16) return FitFast<16>(local.first(count), tol, out);
  if (count <= kFastRowMax) return FitFast<kFastRowMax>(local.first(count), tol, out);
  return false;
}

std::size_t RowFitLanes() { return row_lanes; }

void SetRowFitLanesForTesting(std::size_t lanes) {
#if defined(SCANCLEAN_ROW_FIT_WIDE)
  const std::size_t widest = WidestRowLanes();
  row_lanes = lanes >= 8 && widest >= 8 ? 8 : lanes >= 4 && widest >= 4 ? 4 : 1;
#else
  (void)lanes;
#endif
}

void FitRowsRobust(std::span<const std::span<const Eigen::Vector3d>> rows,
                   std::span<const float> magnitudes, std::span<RobustRowFit> out) {
#if defined(SCANCLEAN_ROW_FIT_WIDE)
  const std::size_t lanes = row_lanes;
  if (lanes > 1) {
    std::span<const Eigen::Vector3d> batch[8];
    double tols[8];
    std::size_t index[8];
    std::size_t n = 0;
    auto flush = [&] {
      RobustRowFit fits[8];
      bool taken[8];
      if (lanes == 8) {
        FitFast8(batch, tols, n, fits, taken);
      } else {
        FitFast4(batch, tols, n, fits, taken);
      }
      for (std::size_t i = 0; i < n; ++i) {
        out[index[i]] = taken[i] ? fits[i] : FitRowRobustGeneric(batch[i], magnitudes[index[i]]);
      }
      n = 0;
    };
    for (std::size_t i = 0; i < rows.size(); ++i) {
      const std::size_t count = std::min<std::size_t>(rows[i].size(), kMaxRowPoints);
      if (count == 0 || count > 16) {
        out[i] = FitRowRobust(rows[i], magnitudes[i]);
        continue;
      }
      batch[n] = rows[i].first(count);
      tols[n] = RoundingTolerance(magnitudes[i]);
      index[n] = i;
      if (++n == lanes) flush();
    }
    if (n > 0) flush();
    return;
  }
#endif
  for (std::size_t i = 0; i < rows.size(); ++i) out[i] = FitRowRobust(rows[i], magnitudes[i]);
}

RobustRowFit FitRowRobustGeneric(std::span<const Eigen::Vector3d> local, float magnitude) {
  const double tol = RoundingTolerance(magnitude);
  auto clean = [tol](double x) { return x <= tol ? 0.0 : x; };
  const std::size_t count = std::min<std::size_t>(local.size(), kMaxRowPoints);
  std::array<double, kMaxRowPoints> residuals, sorted, weights;
  PlaneFit fit = FitPlane(local.first(count));
  auto residuals_of = [&](const PlaneFit& f) {
    for (std::size_t j = 0; j < count; ++j) residuals[j] = clean(f.DistanceToHull(local[j]));
  };
  auto median_residual = [&] {
    std::copy_n(residuals.begin(), count, sorted.begin());
    return MedianInPlace(std::span<double>(sorted.data(), count));
  };
  residuals_of(fit);
  for (int pass = 0; pass < kRobustFitPasses && fit.dimension == 2 && count > 0; ++pass) {
    const double limit = kBiweightC * std::max(kMadToSigma * median_residual(), tol);
    for (std::size_t j = 0; j < count; ++j) {
      const double u = residuals[j] / limit;
      weights[j] = u < 1.0 ? (1.0 - u * u) * (1.0 - u * u) : 0.0;
    }
    const PlaneFit refit =
        FitPlaneWeighted(local.first(count), std::span<const double>(weights.data(), count));
    if (refit.dimension != 2) break;
    fit = refit;
    residuals_of(fit);
  }
  RobustRowFit out;
  out.d = clean(fit.DistanceToHull(Eigen::Vector3d::Zero()));
  out.noise = count > 0 ? kMeanAbsDeviation / kHalfNormalMedian * median_residual() : 0.0;
  out.hull.centroid = fit.centroid;
  out.hull.axis = fit.dimension == 1 ? fit.major_axis : fit.normal;
  out.hull.dimension = fit.dimension;
  return out;
}

}  // namespace scanclean::row_fit
