// The options of outlier removal (paper §5.3) declared once, and the `outliers` registry entry.
#include <memory>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/tools/outliers/outliers.h"
#include "server/tools/tool_definition.h"

namespace scanclean {
namespace {

constexpr OptionChoice<OutlierCombineMode> kCombineModes[] = {
    {"linear", OutlierCombineMode::kLinear},
    {"max", OutlierCombineMode::kMax},
};

constexpr OptionChoice<OutlierPlaneScale> kPlaneScales[] = {
    {"local", OutlierPlaneScale::kLocal},
    {"neighbourhood", OutlierPlaneScale::kNeighbourhood},
    {"consensus", OutlierPlaneScale::kConsensus},
};

absl::Status SomeWeight(const OutlierCombination& c) {
  if (c.w_plane + c.w_miniball + c.w_reciprocity + c.w_statistical > 0.0) return absl::OkStatus();
  return absl::InvalidArgumentError(
      "w_plane, w_miniball, w_reciprocity and w_statistical are all 0: at least one weight must "
      "be > 0");
}

absl::Status OneCut(const OutlierOptions& o) {
  if (o.threshold.has_value() && o.percent.has_value()) {
    return absl::InvalidArgumentError("threshold and percent are exclusive: set one of them");
  }
  return absl::OkStatus();
}

// Removal through the caller's cache of criteria: the same ids as RemoveOutliers.
absl::StatusOr<Edit> RemoveCachedOutliers(const ToolInput& in, const OutlierOptions& options) {
  bool cached = false;
  absl::StatusOr<std::shared_ptr<const OutlierScores>> scores =
      in.outlier_scores->Classify(in.view, in.scope, options, in.interrupter, &cached);
  if (!scores.ok()) return scores.status();
  const std::vector<float> combined = CombineScores(**scores, options.combination);
  Edit edit;
  edit.removed = SelectOutliers(**scores, combined, options);
  edit.stats = OutlierStats(**scores, options);
  if (WasCancelled(in.interrupter)) return absl::CancelledError("outliers cancelled");
  if (in.info != nullptr) in.info->scores_cached = cached;
  return edit;
}

}  // namespace

bool ParseOutlierCombineMode(std::string_view name, OutlierCombineMode* mode) {
  return ParseChoice(kCombineModes, name, mode);
}

std::string_view OutlierCombineModeName(OutlierCombineMode mode) {
  return ChoiceName(kCombineModes, mode);
}

bool ParseOutlierPlaneScale(std::string_view name, OutlierPlaneScale* scale) {
  return ParseChoice(kPlaneScales, name, scale);
}

std::string_view OutlierPlaneScaleName(OutlierPlaneScale scale) {
  return ChoiceName(kPlaneScales, scale);
}

const OptionList<OutlierCombination>& OutlierCombinationList() {
  static const auto* const list = new OptionList<OutlierCombination>(
      OptionList<OutlierCombination>()
          .Real("w_plane", &OutlierCombination::w_plane, OptionRange::AtLeast(0),
                "weight of the plane-fit criterion (paper eq. 2-3)")
          .Real("w_miniball", &OutlierCombination::w_miniball, OptionRange::AtLeast(0),
                "weight of the miniball criterion (eq. 4)")
          .Real("w_reciprocity", &OutlierCombination::w_reciprocity, OptionRange::AtLeast(0),
                "weight of the kNN reciprocity criterion (eq. 5)")
          .Real("w_statistical", &OutlierCombination::w_statistical, OptionRange::AtLeast(0),
                "weight of the spacing statistic")
          .Choice("mode", &OutlierCombination::mode, kCombineModes,
                  "combination: linear (paper eq. 6, weights normalised to sum 1) or max (the "
                  "largest weighted criterion)")
          .Check(SomeWeight));
  return *list;
}

absl::Status Validate(const OutlierCombination& combination) {
  return OutlierCombinationList().Validate(combination);
}

const OptionList<OutlierOptions>& OutlierOptionList() {
  static const auto* const list = new OptionList<OutlierOptions>(
      OptionList<OutlierOptions>()
          .Int("k", &OutlierOptions::k,
               OptionRange::Closed(OutlierOptions::kMinK, OutlierOptions::kMaxK),
               "neighbours per point; auto: 16, or 32 on a scan whose noise is about a third "
               "of its spacing or more")
          .Unit("points")
          .Int("skip", &OutlierOptions::skip, OptionRange::Closed(0, OutlierOptions::kMaxSkip),
               "cluster skip l (paper 5.3.4): the l nearest neighbours are passed over; auto: from "
               "the sizes of the tight groups in the scope")
          .Unit("points")
          .Choice("plane_scale", &OutlierOptions::plane_scale, kPlaneScales,
                  "plane-fit distance and noise scale: local (paper eq. 3), neighbourhood or "
                  "consensus")
          .Include(&OutlierOptions::combination, OutlierCombinationList(), "")
          .Real("threshold", &OutlierOptions::threshold, OptionRange::Closed(0, 1),
                absl::StrCat("remove combined scores above this; auto: ",
                             FormatOptionNumber(OutlierOptions::kDefaultThreshold),
                             " unless percent is given"))
          .Real("percent", &OutlierOptions::percent, OptionRange::Closed(0, 100),
                "remove exactly this share of the scope, highest scores first; instead of "
                "threshold")
          .Unit("%")
          .OffWhenUnset()
          .Threads(&OutlierOptions::threads)
          .Check(OneCut));
  return *list;
}

absl::Status Validate(const OutlierOptions& options) {
  return OutlierOptionList().Validate(options);
}

absl::StatusOr<OutlierOptions> ParseOutlierOptions(const OptionValues& params) {
  return OutlierOptionList().Parse(params, "outliers");
}

const ToolDefinition& OutliersTool() {
  static const auto* const tool = new ToolDefinition(
      "outliers",
      "removes outliers scored by plane fit, miniball, kNN reciprocity and a spacing statistic "
      "(paper 5.3)",
      ScopePolicy::kAllByDefault, OutlierOptionList(),
      [](const ToolInput& in, const OutlierOptions& options) -> absl::StatusOr<Edit> {
        if (in.info != nullptr) in.info->scored = true;
        if (in.outlier_scores != nullptr) return RemoveCachedOutliers(in, options);
        return RemoveOutliers(in.view, ResolveScope(in.view, in.scope), options, in.interrupter);
      });
  return *tool;
}

}  // namespace scanclean
