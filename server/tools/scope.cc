#include "server/tools/scope.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "server/core/radix_sort.h"
#include "server/core/status_util.h"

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

namespace {

constexpr char kScopeKey[] = "scope";
constexpr char kBrushKey[] = "brush";

}  // namespace

std::vector<OptionInfo> ScopeOptions(ScopePolicy policy) {
  OptionInfo scope;
  scope.name = kScopeKey;
  scope.type = OptionType::kChoice;
  OptionInfo brush;
  brush.name = kBrushKey;
  brush.type = OptionType::kBrush;
  brush.unit = "world coordinates";
  brush.help = "only the points inside this volume; implies scope=brush";
  switch (policy) {
    case ScopePolicy::kAllByDefault:
      scope.choices = {"all", "brush", "selection"};
      scope.default_value = "all";
      scope.help = "where the tool applies: every point, the brush volume or the selection";
      break;
    case ScopePolicy::kExplicit:
      scope.choices = {"all", "brush", "selection"};
      scope.required = true;
      scope.help =
          "required (or brush=): the brush volume, the selection, or all = every point; a "
          "request naming no scope is refused";
      break;
    case ScopePolicy::kBrush:
      scope.choices = {"brush"};
      scope.default_value = "brush";
      scope.help = "a brush volume only";
      brush.required = true;
      brush.help = "required: the volume the tool works in";
      break;
  }
  return {scope, brush};
}

bool IsScopeKey(std::string_view key) { return key == kScopeKey || key == kBrushKey; }

absl::StatusOr<std::optional<ToolScope>> TakeScopeOptions(std::string_view tool,
                                                          OptionValues* params) {
  std::optional<ToolScope> scope;
  if (auto it = params->find(kScopeKey); it != params->end()) {
    ToolScope named;
    if (it->second == "all") {
      named.kind = ToolScope::Kind::kAll;
    } else if (it->second == "brush") {
      named.kind = ToolScope::Kind::kBrush;
    } else if (it->second == "selection") {
      named.kind = ToolScope::Kind::kSelection;
    } else {
      return absl::InvalidArgumentError(absl::StrCat(AbslView(tool), ": scope='", it->second,
                                                     "' is invalid; scope must be all, brush "
                                                     "or selection"));
    }
    scope = named;
    params->erase(it);
  }
  if (auto it = params->find(kBrushKey); it != params->end()) {
    absl::StatusOr<Brush> brush = ParseBrush(it->second);
    if (!brush.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat(AbslView(tool), ": brush: ", brush.status().message()));
    }
    if (scope.has_value() && scope->kind != ToolScope::Kind::kBrush) {
      return absl::InvalidArgumentError(
          absl::StrCat(AbslView(tool), ": brush= given with scope=", ScopeKindName(scope->kind),
                       " (a brush implies scope=brush)"));
    }
    scope = ToolScope{.kind = ToolScope::Kind::kBrush, .brush = *brush};
    params->erase(it);
  } else if (scope.has_value() && scope->kind == ToolScope::Kind::kBrush) {
    return absl::InvalidArgumentError(
        absl::StrCat(AbslView(tool), ": scope=brush needs brush=box|ellipsoid:..."));
  }
  return scope;
}

absl::Status CheckScopePolicy(std::string_view tool, ScopePolicy policy, const ToolScope& scope) {
  switch (policy) {
    case ScopePolicy::kAllByDefault:
      return absl::OkStatus();
    case ScopePolicy::kExplicit:
      if (scope.kind != ToolScope::Kind::kAll || !scope.implicit) return absl::OkStatus();
      return absl::InvalidArgumentError(absl::StrCat(
          AbslView(tool), ": no scope given, and ", AbslView(tool),
          " works on every point of its scope: name one, a brush (brush=..., --brush), the "
          "selection (scope=selection, --selection), or scope=all for every point"));
    case ScopePolicy::kBrush:
      if (scope.kind == ToolScope::Kind::kBrush) return absl::OkStatus();
      return absl::InvalidArgumentError(absl::StrCat(
          AbslView(tool),
          ": needs a brush (brush=box|ellipsoid:...): it works inside a volume, and scope=",
          ScopeKindName(scope.kind), scope.implicit ? " (the default)" : "", " has none"));
  }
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
