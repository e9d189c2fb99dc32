#include "server/tools/scope.h"

#include <algorithm>

#include "server/core/mls.h"

namespace scanclean {

const char* ScopeKindName(ToolScope::Kind kind) {
  switch (kind) {
    case ToolScope::Kind::kAll:
      return "all";
    case ToolScope::Kind::kBrush:
      return "brush";
    case ToolScope::Kind::kSelection:
      return "selection";
  }
  return "all";
}

absl::Status Validate(const ToolScope& scope) {
  if (scope.kind == ToolScope::Kind::kBrush) return Validate(scope.brush);
  return absl::OkStatus();
}

std::vector<Slot> SlotsInBrush(const PointSet& points, const HashGrid& grid,
                               const BrushVolume& volume) {
  std::vector<Slot> slots;
  const auto positions = points.positions();
  grid.ForEachInBox(points, volume.local_bounds(), [&](Slot slot) {
    if (points.is_live(slot) && volume.Contains(positions[slot])) slots.push_back(slot);
  });
  SortSlots(&slots);
  slots.erase(std::unique(slots.begin(), slots.end()), slots.end());
  return slots;
}

std::vector<Slot> ResolveScope(const PointView& view, const ToolScope& scope) {
  const PointSet& points = view.points;
  std::vector<Slot> slots;
  switch (scope.kind) {
    case ToolScope::Kind::kAll: {
      slots.reserve(points.size());
      for (Slot s = 0; s < points.slot_count(); ++s) {
        if (points.is_live(s)) slots.push_back(s);
      }
      return slots;
    }
    case ToolScope::Kind::kBrush: {
      if (!Validate(scope.brush).ok()) return slots;
      const BrushVolume volume(scope.brush, points.origin());
      return SlotsInBrush(points, view.grid, volume);
    }
    case ToolScope::Kind::kSelection: {
      slots.reserve(view.selection.size());
      for (PointId id : view.selection.ids()) {
        const Slot slot = points.SlotOf(id);
        if (slot != kNoSlot) slots.push_back(slot);
      }
      std::sort(slots.begin(), slots.end());
      return slots;
    }
  }
  return slots;
}

}  // namespace scanclean
