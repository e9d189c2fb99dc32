#include "server/tools/row_fit.h"

#include <algorithm>
#include <array>
#include <cfloat>
#include <cmath>
#include <cstdint>
#include <limits>

#include "server/core/plane_fit.h"
#include "server/tools/outliers.h"

namespace scanclean::row_fit {
namespace {

// Batcher's odd-even merge sorting network on 16 inputs (63 compare-exchanges), built at
// compile time from the iterative formulation.
struct CompareExchange {
  std::uint8_t a, b;
};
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
inline void SortNetwork16(double* v) {
#pragma GCC unroll 64
  for (int c = 0; c < kNetwork16Size; ++c) {
    const double a = v[kNetwork16[c].a];
    const double b = v[kNetwork16[c].b];
    v[kNetwork16[c].a] = std::min(a, b);
    v[kNetwork16[c].b] = std::max(a, b);
  }
}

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
  const double tol = RoundingTolerance(magnitude);
  auto clean = [tol](double x) { return x <= tol ? 0.0 : x; };
  const std::size_t count = std::min<std::size_t>(local.size(), OutlierOptions::kMaxK);
  std::array<double, OutlierOptions::kMaxK> residuals, sorted, weights;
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
