#include "server/tools/outliers/outliers.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <optional>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/tools/outliers/calibration.h"
#include "server/tools/outliers/criteria.h"
#include "server/tools/outliers/near_scope.h"
#include "server/tools/outliers/scales.h"
#include "server/tools/outliers/select.h"
#include "server/tools/tool_util.h"

namespace scanclean {
namespace {

using outliers_internal::CalibrateCriteria;
using outliers_internal::ChooseScales;
using outliers_internal::ClassifyNearScope;
using outliers_internal::ClassifyOver;

}  // namespace

absl::StatusOr<OutlierScores> ClassifyOutliers(const PointView& view,
                                               std::span<const Slot> scope_slots,
                                               const OutlierOptions& options,
                                               const Interrupter* interrupter) {
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier classification cancelled");
  if (auto status = Validate(options); !status.ok()) return status;
  // The neighbourhood first (the skip may come from the data), then the rows and criteria,
  // then the calibration of the criteria over the scope.
  absl::StatusOr<OutlierScales> scales =
      ChooseScales(view, LiveSortedSlots(view.points, scope_slots), options, interrupter);
  if (!scales.ok()) return scales.status();
  OutlierOptions chosen = options;
  chosen.k = scales->k;
  chosen.skip = scales->skip;
  std::optional<absl::StatusOr<OutlierScores>> near =
      ClassifyNearScope(view, scope_slots, chosen, interrupter);
  absl::StatusOr<OutlierScores> scores =
      near.has_value() ? *std::move(near)
                       : ClassifyOver(view.points, scope_slots, chosen, interrupter);
  if (!scores.ok()) return scores.status();
  const OutlierScales measured = scores->scales;  // the plane fit's noise
  scores->scales = *scales;
  scores->scales.noise = measured.noise;
  scores->scales.noise_floor = measured.noise_floor;
  scores->reach = std::max(scores->reach, scales->profile_reach);
  scores->calibration = CalibrateCriteria(*scores, OutlierOptions::kDefaultThreshold);
  return scores;
}

std::vector<float> CombineScores(const OutlierScores& scores,
                                 const OutlierCombination& combination) {
  const std::size_t n = scores.size();
  std::vector<float> out(n, 0.0f);
  if (!Validate(combination).ok()) return out;
  const double w[4] = {combination.w_plane, combination.w_miniball, combination.w_reciprocity,
                       combination.w_statistical};
  const bool linear = combination.mode == OutlierCombineMode::kLinear;
  const double norm = linear ? w[0] + w[1] + w[2] + w[3] : std::max({w[0], w[1], w[2], w[3]});
  const std::array<float, 4>& f = scores.calibration.factor;
  const float a = static_cast<float>(w[0] / norm) * f[0];
  const float b = static_cast<float>(w[1] / norm) * f[1];
  const float c = static_cast<float>(w[2] / norm) * f[2];
  const float d = static_cast<float>(w[3] / norm) * f[3];
  const float* pl = scores.plane.data();
  const float* mb = scores.miniball.data();
  const float* bi = scores.reciprocity.data();
  const float* st = scores.statistical.data();
  float* o = out.data();
  if (linear) {
    for (std::size_t i = 0; i < n; ++i) {
      o[i] = std::min(1.0f, a * pl[i] + b * mb[i] + c * bi[i] + d * st[i]);
    }
  } else {
    for (std::size_t i = 0; i < n; ++i) {
      o[i] = std::max(std::max(a * pl[i], b * mb[i]), std::max(c * bi[i], d * st[i]));
    }
  }
  return out;
}

std::vector<PointId> SelectOutliers(const OutlierScores& scores, std::span<const float> combined,
                                    const OutlierOptions& options) {
  const std::span<const PointId> ids(scores.ids);
  return SelectOutlierIds(ids.first(std::min(scores.size(), ids.size())), combined, options);
}

absl::StatusOr<Edit> RemoveOutliers(const PointView& view, std::span<const Slot> scope_slots,
                                    const OutlierOptions& options, const Interrupter* interrupter) {
  absl::StatusOr<OutlierScores> scores = ClassifyOutliers(view, scope_slots, options, interrupter);
  if (!scores.ok()) return scores.status();
  const std::vector<float> combined = CombineScores(*scores, options.combination);
  Edit edit;
  edit.removed = SelectOutliers(*scores, combined, options);
  edit.stats = OutlierStats(*scores, options);
  if (WasCancelled(interrupter)) return absl::CancelledError("outlier removal cancelled");
  return edit;
}

std::map<std::string, double> OutlierStats(const OutlierScores& scores,
                                           const OutlierOptions& options) {
  const OutlierScales& s = scores.scales;
  std::map<std::string, double> out = {
      {"k", s.k},
      {"k_auto", s.k_from_data ? 1.0 : 0.0},
      {"roughness", s.roughness},
      {"skip", s.skip},
      {"skip_auto", s.skip_from_data ? 1.0 : 0.0},
      {"skip_probes", static_cast<double>(s.probes)},
      {"skip_group_mates", s.group_mates},
      {"spacing", s.spacing},
      {"noise", s.noise},
      {"noise_floor", s.noise_floor},
  };
  static constexpr const char* kNames[4] = {"plane", "miniball", "reciprocity", "statistical"};
  for (int c = 0; c < 4; ++c) {
    out[absl::StrCat("calibration_", kNames[c])] = scores.calibration.factor[c];
    out[absl::StrCat("body_", kNames[c])] = scores.calibration.body[c];
  }
  out["cut_auto"] = options.threshold.has_value() || options.percent.has_value() ? 0.0 : 1.0;
  if (options.percent.has_value()) {
    out["cut"] = -1.0;
    out["cut_percent"] = *options.percent;
  } else {
    out["cut"] = options.threshold.value_or(OutlierOptions::kDefaultThreshold);
  }
  return out;
}

}  // namespace scanclean
