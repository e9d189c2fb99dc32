// Small helpers shared by the tools of this directory.
#ifndef SCANCLEAN_SERVER_TOOLS_TOOL_UTIL_H_
#define SCANCLEAN_SERVER_TOOLS_TOOL_UTIL_H_

#include <algorithm>
#include <span>
#include <vector>

#include "server/core/point_set.h"
#include "server/core/types.h"

namespace scanclean {

// The live, in-range slots of `slots`, sorted ascending, without repeats.
inline std::vector<Slot> LiveSortedSlots(const PointSet& points, std::span<const Slot> slots) {
  std::vector<Slot> out;
  out.reserve(slots.size());
  for (Slot slot : slots) {
    if (slot < points.slot_count() && points.is_live(slot)) out.push_back(slot);
  }
  if (!std::is_sorted(out.begin(), out.end())) std::sort(out.begin(), out.end());
  out.erase(std::unique(out.begin(), out.end()), out.end());
  return out;
}

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_TOOL_UTIL_H_
