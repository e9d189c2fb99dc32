#include "server/tools/normals_tool.h"

#include <algorithm>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/core/normals.h"
#include "server/tools/tool_definition.h"
#include "server/tools/tool_util.h"

namespace scanclean {

const OptionList<NormalsToolOptions>& NormalsToolOptionList() {
  static const auto* const list = new OptionList<NormalsToolOptions>(
      OptionList<NormalsToolOptions>()
          .Int("k", &NormalsToolOptions::k,
               OptionRange::Closed(NormalsToolOptions::kMinK, NormalsToolOptions::kMaxK),
               "neighbours per covariance fit")
          .Unit("points")
          .Vector3("viewpoint", &NormalsToolOptions::viewpoint,
                   "orient the normals towards this point (world coordinates); unset: the "
                   "estimator's orientation")
          .Threads(&NormalsToolOptions::threads));
  return *list;
}

absl::Status Validate(const NormalsToolOptions& options) {
  return NormalsToolOptionList().Validate(options);
}

const ToolDefinition& NormalsTool() {
  static const auto* const tool = new ToolDefinition(
      "normals",
      "re-estimates normals by PCA of the k nearest neighbours (paper 4.2); adds the normal "
      "column when missing",
      ScopePolicy::kAllByDefault, NormalsToolOptionList(),
      [](const ToolInput& in, const NormalsToolOptions& options) {
        return RecomputeNormals(in.view, ResolveScope(in.view, in.scope), options, in.interrupter);
      });
  return *tool;
}

absl::StatusOr<Edit> RecomputeNormals(const PointView& view, std::span<const Slot> scope_slots,
                                      const NormalsToolOptions& options,
                                      const Interrupter* interrupter) {
  if (WasCancelled(interrupter)) return absl::CancelledError("normals cancelled");
  if (auto status = Validate(options); !status.ok()) return status;
  const PointSet& points = view.points;
  const std::vector<Slot> slots = LiveSortedSlots(points, scope_slots);
  if (slots.empty()) return Edit{};

  NormalOptions estimation;
  estimation.k = options.k;
  estimation.viewpoint = options.viewpoint;
  estimation.threads = options.threads;
  absl::StatusOr<std::vector<Eigen::Vector3f>> normals =
      EstimateNormals(points, slots, estimation, interrupter);
  if (!normals.ok()) return normals.status();
  if (normals->size() != slots.size()) {
    return absl::InternalError("normal estimation returned the wrong number of normals");
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("normals cancelled");

  Edit edit;
  edit.changed = MakeBatchFor(points, slots.size());
  for (Slot slot : slots) AppendPoint(points, slot, &edit.changed);
  edit.changed.normals = std::move(*normals);
  if (!points.has_normals()) edit.add_columns |= kNormalColumn;
  return edit;
}

}  // namespace scanclean
