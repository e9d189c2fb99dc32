#include "server/tools/eraser.h"

#include <algorithm>

#include "server/tools/tool_definition.h"

namespace scanclean {

const OptionList<EraseOptions>& EraseOptionList() {
  static const auto* const list = new OptionList<EraseOptions>();
  return *list;
}

absl::Status Validate(const EraseOptions& options) { return EraseOptionList().Validate(options); }

const ToolDefinition& EraseTool() {
  static const auto* const tool = new ToolDefinition(
      "erase", "removes every point of the scope (paper 5.2)", ScopePolicy::kExplicit,
      EraseOptionList(), [](const ToolInput& in, const EraseOptions& options) {
        return ErasePoints(in.view, ResolveScope(in.view, in.scope), options, in.interrupter);
      });
  return *tool;
}

absl::StatusOr<Edit> ErasePoints(const PointView& view, std::span<const Slot> scope_slots,
                                 const EraseOptions& options, const Interrupter* interrupter) {
  if (WasCancelled(interrupter)) return absl::CancelledError("erase cancelled");
  if (auto status = Validate(options); !status.ok()) return status;
  const PointSet& points = view.points;
  Edit edit;
  edit.removed.reserve(scope_slots.size());
  constexpr std::size_t kPollInterval = 1u << 16;
  for (std::size_t i = 0; i < scope_slots.size(); ++i) {
    if (i % kPollInterval == kPollInterval - 1 && WasCancelled(interrupter)) {
      return absl::CancelledError("erase cancelled");
    }
    const Slot slot = scope_slots[i];
    if (slot < points.slot_count() && points.is_live(slot)) edit.removed.push_back(points.id(slot));
  }
  std::sort(edit.removed.begin(), edit.removed.end());
  edit.removed.erase(std::unique(edit.removed.begin(), edit.removed.end()), edit.removed.end());
  if (WasCancelled(interrupter)) return absl::CancelledError("erase cancelled");
  return edit;
}

}  // namespace scanclean
