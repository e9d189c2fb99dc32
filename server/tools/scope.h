// Scope resolution: which points a tool works on (all, the brush volume or the selection).
#ifndef SCANCLEAN_SERVER_TOOLS_SCOPE_H_
#define SCANCLEAN_SERVER_TOOLS_SCOPE_H_

#include <vector>

#include "absl/status/status.h"
#include "server/core/brush.h"
#include "server/core/point_view.h"
#include "server/core/types.h"

namespace scanclean {

// Where a tool applies.
struct ToolScope {
  enum class Kind { kAll, kBrush, kSelection };
  Kind kind = Kind::kAll;
  Brush brush;  // used when kind == kBrush (world coordinates)
};

// "all", "brush" or "selection".
const char* ScopeKindName(ToolScope::Kind kind);

// InvalidArgument when a brush scope carries an invalid brush.
absl::Status Validate(const ToolScope& scope);

// The live slots of `view.points` in `scope`, sorted ascending (so that results do not depend
// on the grid's internal order):
//   kAll       every live slot, O(n);
//   kBrush     the grid's slots in the brush volume's local bounds that the volume contains,
//              O(points near the brush), independent of the session size;
//   kSelection the slots of the selection's ids that are still live, O(selection).
// The brush must be valid (see Validate); an invalid brush yields no slots.
std::vector<Slot> ResolveScope(const PointView& view, const ToolScope& scope);

// The brush part of ResolveScope: live slots inside `volume`, sorted ascending.
std::vector<Slot> SlotsInBrush(const PointSet& points, const HashGrid& grid,
                               const BrushVolume& volume);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_SCOPE_H_
