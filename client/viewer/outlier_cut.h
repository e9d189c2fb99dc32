// The outlier panel's cut (paper §5.3.4, Fig. 5): which points its red preview shows for a
// threshold or a percentage, from the scores a ClassifyOutliers answer transported.
#ifndef SCANCLEAN_CLIENT_VIEWER_OUTLIER_CUT_H_
#define SCANCLEAN_CLIENT_VIEWER_OUTLIER_CUT_H_

#include <string>
#include <vector>

#include "client/lib/session_handle.h"
#include "server/core/types.h"

namespace scanclean::viewer {

struct OutlierCut {
  bool by_percent = false;
  double value = 0.85;  // the threshold in [0, 1], or the percentage in [0, 100]

  // The `outliers` parameter that asks the tool for this cut ("threshold" or "percent") and
  // its value as text (full precision).
  std::string key() const { return by_percent ? "percent" : "threshold"; }
  std::string FormatValue() const;
};

// The threshold next to `t` (clamped to [0, 1]; within half a step of the 16-bit score grid)
// that splits no step of the grid: the float just below the smallest score the transport
// rounds to a step, so that a (float) score is above it exactly when its transported score
// is, and a threshold preview shows exactly the points the tool then removes. Sent with nine
// significant digits, it reaches the tool as the same float.
double SnapThreshold(double t);

// The ids the cut takes from the combined scores of `preview` (ascending), by the rules of the
// tool (TopScoredIds, IdsScoredAbove). A percentage ranks the transported scores: points whose
// scores round to the cut's 16-bit value are ranked by id, where the tool ranks their exact
// scores.
std::vector<PointId> PreviewIds(const client::OutlierPreview& preview, const OutlierCut& cut);

}  // namespace scanclean::viewer

#endif  // SCANCLEAN_CLIENT_VIEWER_OUTLIER_CUT_H_
