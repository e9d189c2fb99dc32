#include "server/tools/radii_tool.h"

#include <cmath>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/core/splat_radii.h"
#include "server/tools/tool_definition.h"
#include "server/tools/tool_util.h"

namespace scanclean {

const OptionList<RadiiToolOptions>& RadiiToolOptionList() {
  static const auto* const list = new OptionList<RadiiToolOptions>(
      OptionList<RadiiToolOptions>()
          .Int("k", &RadiiToolOptions::k,
               OptionRange::Closed(RadiiToolOptions::kMinK, RadiiToolOptions::kMaxK),
               "neighbours whose spacing sets a point's radius")
          .Unit("points")
          .Real("scale", &RadiiToolOptions::scale,
                OptionRange::OpenClosed(0, RadiiToolOptions::kMaxScale),
                "factor on the spacing-derived radius")
          .Threads(&RadiiToolOptions::threads));
  return *list;
}

absl::Status Validate(const RadiiToolOptions& options) {
  return RadiiToolOptionList().Validate(options);
}

const ToolDefinition& RadiiTool() {
  static const auto* const tool = new ToolDefinition(
      "radii",
      "re-estimates splat radii from the spacing of the k nearest neighbours (paper 5.6); adds "
      "the radius column when missing",
      ScopePolicy::kAllByDefault, RadiiToolOptionList(),
      [](const ToolInput& in, const RadiiToolOptions& options) {
        return RecomputeSplatRadii(in.view, ResolveScope(in.view, in.scope), options,
                                   in.interrupter);
      });
  return *tool;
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
