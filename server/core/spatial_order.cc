#include "server/core/spatial_order.h"

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <memory>
#include <utility>
#include <vector>

#include "server/core/grid_cells.h"
#include "server/core/morton.h"
#include "server/core/radix_sort.h"

namespace scanclean {
namespace {

using grid_cells::CellCoord;
using grid_cells::CoordOf;
using grid_cells::kCoordMax;

// Z-order (Morton) code of the cell of `p`, relative to the cell `lo`.
std::uint64_t CellMortonCode(const Eigen::Vector3f& p, float inv_cell, const CellCoord& lo) {
  return MortonCode(static_cast<std::uint64_t>(CoordOf(p.x(), inv_cell) - lo[0]),
                    static_cast<std::uint64_t>(CoordOf(p.y(), inv_cell) - lo[1]),
                    static_cast<std::uint64_t>(CoordOf(p.z(), inv_cell) - lo[2]));
}

}  // namespace

std::vector<Slot> SpatialSlotOrder(const PointSet& set, float cell_size) {
  if (!(cell_size > 0.0f) || !std::isfinite(cell_size)) cell_size = 1.0f;
  const float inv_cell = 1.0f / cell_size;
  const auto positions = set.positions();
  // Cell coordinates relative to the lowest occupied cell, so that the codes use few bits.
  CellCoord lo{kCoordMax, kCoordMax, kCoordMax};
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (!set.is_live(s)) continue;
    for (int a = 0; a < 3; ++a) lo[a] = std::min(lo[a], CoordOf(positions[s][a], inv_cell));
  }
  std::uint64_t all_bits = 0;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) all_bits |= CellMortonCode(positions[s], inv_cell, lo);
  }
  const int code_bits = std::bit_width(all_bits);
  std::vector<Slot> order;
  order.reserve(set.size());
  if (code_bits <= 32) {
    // Common case: code and slot packed in 8 bytes (ties stay in slot order).
    std::vector<std::uint64_t> items;
    items.reserve(set.size());
    for (Slot s = 0; s < set.slot_count(); ++s) {
      if (set.is_live(s)) items.push_back(CellMortonCode(positions[s], inv_cell, lo) << 32 | s);
    }
    RadixSortByBits(&items, 32, code_bits, [](std::uint64_t item) { return item; });
    for (std::uint64_t item : items) order.push_back(static_cast<Slot>(item));
  } else {
    struct Keyed {
      std::uint64_t code;
      Slot slot;
    };
    std::vector<Keyed> items;
    items.reserve(set.size());
    for (Slot s = 0; s < set.slot_count(); ++s) {
      if (set.is_live(s)) items.push_back(Keyed{CellMortonCode(positions[s], inv_cell, lo), s});
    }
    RadixSortByBits(&items, 0, code_bits, [](const Keyed& item) { return item.code; });
    for (const Keyed& item : items) order.push_back(item.slot);
  }
  return order;
}

}  // namespace scanclean
