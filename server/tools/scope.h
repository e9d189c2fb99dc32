// Scope resolution: which points a tool works on (all, the brush volume or the selection).
#ifndef SCANCLEAN_SERVER_TOOLS_SCOPE_H_
#define SCANCLEAN_SERVER_TOOLS_SCOPE_H_

#include <optional>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/brush.h"
#include "server/core/options.h"
#include "server/core/point_view.h"
#include "server/core/types.h"

namespace scanclean {

// Where a tool applies.
struct ToolScope {
  enum class Kind { kAll, kBrush, kSelection };
  Kind kind = Kind::kAll;
  Brush brush;  // used when kind == kBrush (world coordinates)
  // kAll only because the request named no scope (no scope=, brush= or wire scope field);
  // tools with ScopePolicy::kExplicit refuse it.
  bool implicit = false;
};

// "all", "brush" or "selection".
const char* ScopeKindName(ToolScope::Kind kind);

// InvalidArgument when a brush scope carries an invalid brush.
absl::Status Validate(const ToolScope& scope);

// Which scopes a tool runs on, declared with the tool.
enum class ScopePolicy {
  // Any scope; a request that names none works on every point (normals, radii, outliers,
  // smooth, relax: they change or remove only what their criteria pick).
  kAllByDefault,
  // Destructive in the whole scope (erase): a brush, the selection, or scope=all given
  // explicitly; a request that names no scope is refused instead of removing every point.
  kExplicit,
  // A brush volume only (spray: it fills a volume, not a set of points).
  kBrush,
};

// The scope keys `scope` and `brush` as a tool with `policy` lists them (ListTools).
std::vector<OptionInfo> ScopeOptions(ScopePolicy policy);
bool IsScopeKey(std::string_view key);

// Moves the scope keys out of `params`: `scope=all|brush|selection` and `brush=<spec>`
// (ParseBrush; a brush implies scope=brush). nullopt when neither is given. InvalidArgument
// naming `tool` for a bad value, a brush with another scope, or scope=brush without a brush.
absl::StatusOr<std::optional<ToolScope>> TakeScopeOptions(std::string_view tool,
                                                          OptionValues* params);

// InvalidArgument naming `tool` when `scope` breaks `policy` (an implicit whole-set scope for
// kExplicit, anything but a brush for kBrush).
absl::Status CheckScopePolicy(std::string_view tool, ScopePolicy policy, const ToolScope& scope);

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
