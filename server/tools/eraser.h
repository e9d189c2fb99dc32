// The eraser (paper §5.2).
#ifndef SCANCLEAN_SERVER_TOOLS_ERASER_H_
#define SCANCLEAN_SERVER_TOOLS_ERASER_H_

#include <span>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/edit.h"
#include "server/core/interrupter.h"
#include "server/core/options.h"
#include "server/core/point_view.h"
#include "server/core/types.h"

namespace scanclean {

// The eraser has no parameters: what it removes is decided entirely by its scope (the brush
// volume, the selection, or everything).
struct EraseOptions {};

// No options to declare; the eraser's ScopePolicy is kExplicit (a request naming no scope is
// refused instead of erasing every point).
const OptionList<EraseOptions>& EraseOptionList();

// Always OK (kept so that every tool has the same shape).
absl::Status Validate(const EraseOptions& options);

// Removes every point of the scope: returns an Edit whose `removed` lists the ids of the live
// slots in `scope_slots`, in ascending id order, and nothing else.
//
// Paper §5.2 ("the most primitive tool simply removes all selected points, or points within
// the volumetric brush"). No deviation; the scope is resolved by the caller (ResolveScope), so
// the cost is O(|scope_slots|) whatever the session size. Slots that are not live or out of
// range are ignored, as are repeated slots. Points outside the scope are not touched, and the
// session restores erased points under their own ids on undo.
//
// Single-threaded and deterministic. A cancelled `interrupter` (checked before starting and
// every 65536 points) yields absl::CancelledError and no Edit.
absl::StatusOr<Edit> ErasePoints(const PointView& view, std::span<const Slot> scope_slots,
                                 const EraseOptions& options,
                                 const Interrupter* interrupter = nullptr);

class ToolDefinition;
// The registry entry of `erase`.
const ToolDefinition& EraseTool();

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_ERASER_H_
