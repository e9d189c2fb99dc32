#include "server/tools/normals_tool.h"

#include <algorithm>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/core/normals.h"
#include "server/tools/tool_util.h"

namespace scanclean {

absl::Status Validate(const NormalsToolOptions& options) {
  if (options.k < NormalsToolOptions::kMinK || options.k > NormalsToolOptions::kMaxK) {
    return absl::InvalidArgumentError(absl::StrCat("k must be in [", NormalsToolOptions::kMinK,
                                                   ", ", NormalsToolOptions::kMaxK, "], got ",
                                                   options.k));
  }
  if (options.threads < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("threads must be >= 0 (0 = all cores), got ", options.threads));
  }
  if (options.viewpoint.has_value() && !options.viewpoint->allFinite()) {
    return absl::InvalidArgumentError("viewpoint must be finite");
  }
  return absl::OkStatus();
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
