#include "client/viewer/outlier_cut.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_format.h"
#include "server/core/scores.h"

namespace scanclean::viewer {

std::string OutlierCut::FormatValue() const { return absl::StrFormat("%.9g", value); }

double SnapThreshold(double t) {
  if (!(t >= 0.0)) t = 0.0;  // also NaN
  t = std::min(t, 1.0);
  // The grid step k + 1 nearest above t (k in [0, 65534]), and the smallest float score that
  // the transport rounds to it: the threshold is the float just below that score, so that
  // score > threshold (the tool's test, in float) holds exactly when the rounded score is
  // k + 1 or more.
  const auto quantized = [](float x) { return QuantizeScores(std::span<const float>(&x, 1))[0]; };
  const double k = std::clamp(std::round(t * 65535.0 - 0.5), 0.0, 65534.0);
  const auto step = static_cast<std::uint16_t>(k + 1.0);
  float first = static_cast<float>((k + 0.5) / 65535.0);
  while (quantized(first) < step) first = std::nextafter(first, 2.0f);
  for (float below = std::nextafter(first, -1.0f); quantized(below) >= step;
       below = std::nextafter(below, -1.0f)) {
    first = below;
  }
  return std::nextafter(first, -1.0f);
}

std::vector<PointId> PreviewIds(const client::OutlierPreview& preview, const OutlierCut& cut) {
  std::vector<float> combined(preview.combined.size());
  for (std::size_t i = 0; i < combined.size(); ++i) {
    combined[i] = DequantizeScore(preview.combined[i]);
  }
  const std::span<const PointId> ids(preview.ids);
  if (cut.by_percent) {
    return TopScoredIds(ids, combined,
                        PercentCount(cut.value, std::min(ids.size(), combined.size())));
  }
  return IdsScoredAbove(ids, combined, static_cast<float>(cut.value));
}

}  // namespace scanclean::viewer
