#include "server/tools/radii_tool.h"

#include <cmath>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/core/splat_radii.h"
#include "server/tools/tool_util.h"

namespace scanclean {

absl::Status Validate(const RadiiToolOptions& options) {
  if (options.k < RadiiToolOptions::kMinK || options.k > RadiiToolOptions::kMaxK) {
    return absl::InvalidArgumentError(absl::StrCat("k must be in [", RadiiToolOptions::kMinK, ", ",
                                                   RadiiToolOptions::kMaxK, "], got ", options.k));
  }
  if (!std::isfinite(options.scale) || options.scale <= 0.0f ||
      options.scale > RadiiToolOptions::kMaxScale) {
    return absl::InvalidArgumentError(absl::StrCat(
        "scale must be in (0, ", RadiiToolOptions::kMaxScale, "], got ", options.scale));
  }
  if (options.threads < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("threads must be >= 0 (0 = all cores), got ", options.threads));
  }
  return absl::OkStatus();
}

absl::StatusOr<Edit> RecomputeSplatRadii(const PointView& view, std::span<const Slot> scope_slots,
                                         const RadiiToolOptions& options,
                                         const Interrupter* interrupter) {
  if (WasCancelled(interrupter)) return absl::CancelledError("radii cancelled");
  if (auto status = Validate(options); !status.ok()) return status;
  const PointSet& points = view.points;
  const std::vector<Slot> slots = LiveSortedSlots(points, scope_slots);
  if (slots.empty()) return Edit{};

  SplatRadiusOptions estimation;
  estimation.k = options.k;
  estimation.scale = options.scale;
  estimation.threads = options.threads;
  absl::StatusOr<std::vector<float>> radii =
      EstimateSplatRadii(points, slots, estimation, interrupter);
  if (!radii.ok()) return radii.status();
  if (radii->size() != slots.size()) {
    return absl::InternalError("radius estimation returned the wrong number of radii");
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("radii cancelled");

  Edit edit;
  edit.changed = MakeBatchFor(points, slots.size());
  for (Slot slot : slots) AppendPoint(points, slot, &edit.changed);
  edit.changed.radii = std::move(*radii);
  if (!points.has_radii()) edit.add_columns |= kRadiusColumn;
  return edit;
}

}  // namespace scanclean
