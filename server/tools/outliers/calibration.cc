#include "server/tools/outliers/calibration.h"

#include <algorithm>
#include <cmath>
#include <vector>

namespace scanclean::outliers_internal {
namespace {

// The q-quantile (nearest rank) of `v` (reordered); v not empty.
float Quantile(std::vector<float>& v, double q) {
  const std::size_t rank = static_cast<std::size_t>(std::ceil(q * static_cast<double>(v.size())));
  const std::size_t index = std::min(v.size(), std::max<std::size_t>(rank, 1)) - 1;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(index), v.end());
  return v[index];
}

// chi / (1 - chi), large for chi near 1.
double Odds(double chi) { return chi / std::max(1.0 - chi, 1e-9); }

}  // namespace

OutlierCalibration CalibrateCriteria(const OutlierScores& scores, double cut) {
  OutlierCalibration out;
  const std::size_t n = scores.size();
  if (n < kMinCalibratedScope) return out;
  const std::size_t stride = (n + kQuantileSample - 1) / kQuantileSample;
  const std::vector<float>* columns[4] = {&scores.plane, &scores.miniball, &scores.reciprocity,
                                          &scores.statistical};
  std::vector<float> sample;
  for (int c = 0; c < 4; ++c) {
    sample.clear();
    for (std::size_t i = 0; i < n; i += stride) sample.push_back((*columns[c])[i]);
    double body = 1.0;
    for (int q = 0; q < 3; ++q) {
      if (!(kIdealBody[c][q] > 0.0)) continue;
      body = std::max(body, Odds(Quantile(sample, kBodyQuantiles[q])) / kIdealBody[c][q]);
    }
    out.body[c] = static_cast<float>(body);
    if (body <= kBodyTolerance) continue;
    if (c == 2) {
      // Reciprocity takes k + 1 values (fractions of k): no tail to cap; off.
      out.factor[c] = 0.0f;
      continue;
    }
    const double tail = Quantile(sample, 1.0 - kUncalibratedShare);
    out.factor[c] = static_cast<float>(cut / std::max(cut, tail));
  }
  return out;
}

}  // namespace scanclean::outliers_internal
