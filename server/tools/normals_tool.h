// The normals tool: PCA normal estimation over a scope (paper §4.2).
#ifndef SCANCLEAN_SERVER_TOOLS_NORMALS_TOOL_H_
#define SCANCLEAN_SERVER_TOOLS_NORMALS_TOOL_H_

#include <Eigen/Core>
#include <optional>
#include <span>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/edit.h"
#include "server/core/interrupter.h"
#include "server/core/options.h"
#include "server/core/point_view.h"
#include "server/core/types.h"

namespace scanclean {

struct NormalsToolOptions {
  // Neighbours per covariance fit (points), in [kMinK, kMaxK].
  int k = 16;
  // Normals are flipped to face this point (world coordinates, scan units); unset keeps the
  // orientation the estimator chooses.
  std::optional<Eigen::Vector3d> viewpoint;
  // Worker threads; 0 uses every core.
  int threads = 0;

  static constexpr int kMinK = 3;
  static constexpr int kMaxK = 256;
};

// The options of `normals`, declared once: k, viewpoint, threads.
const OptionList<NormalsToolOptions>& NormalsToolOptionList();

// InvalidArgument naming the field and its bound (NormalsToolOptionList).
absl::Status Validate(const NormalsToolOptions& options);

// Re-estimates the normal of every live point in `scope_slots` by principal component
// analysis of its k nearest neighbours (drawn from all live points, not only the scope) and
// returns an Edit changing those points' normals, every other attribute kept. When the
// session has no normal column the Edit adds it (Edit::add_columns); points outside the scope
// then get zero normals.
//
// Paper §4.2 (normals from the covariance of the local neighbourhood); the estimation itself
// is EstimateNormals in server/core/normals.h. Parallel inside EstimateNormals; the result
// does not depend on the thread count. Cancellation (before starting or inside the
// estimation) yields absl::CancelledError and no Edit.
absl::StatusOr<Edit> RecomputeNormals(const PointView& view, std::span<const Slot> scope_slots,
                                      const NormalsToolOptions& options,
                                      const Interrupter* interrupter = nullptr);

class ToolDefinition;
// The registry entry of `normals`.
const ToolDefinition& NormalsTool();

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_NORMALS_TOOL_H_
