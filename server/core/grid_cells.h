// The packed integer cell coordinates of HashGrid's cells, shared by the index (hash_grid.cc),
// SpatialSlotOrder (spatial_order.cc) and EstimateCellSize (cell_size.cc). Internal to
// scanclean_core.
#ifndef SCANCLEAN_SERVER_CORE_GRID_CELLS_H_
#define SCANCLEAN_SERVER_CORE_GRID_CELLS_H_

#include <array>
#include <cstdint>

namespace scanclean::grid_cells {

// Cell coordinates are packed as three 21-bit fields of a 64-bit key.
inline constexpr int kKeyBits = 21;
inline constexpr std::int64_t kCoordBias = std::int64_t{1} << (kKeyBits - 1);  // 2^20
inline constexpr std::int64_t kCoordMin = -kCoordBias;
inline constexpr std::int64_t kCoordMax = kCoordBias - 1;

using CellCoord = std::array<std::int64_t, 3>;

inline std::uint64_t PackKey(const CellCoord& c) {
  const std::uint64_t mask = (std::uint64_t{1} << kKeyBits) - 1;
  return (static_cast<std::uint64_t>(c[0] + kCoordBias) & mask) |
         ((static_cast<std::uint64_t>(c[1] + kCoordBias) & mask) << kKeyBits) |
         ((static_cast<std::uint64_t>(c[2] + kCoordBias) & mask) << (2 * kKeyBits));
}

inline CellCoord UnpackKey(std::uint64_t key) {
  const std::uint64_t mask = (std::uint64_t{1} << kKeyBits) - 1;
  return {static_cast<std::int64_t>(key & mask) - kCoordBias,
          static_cast<std::int64_t>((key >> kKeyBits) & mask) - kCoordBias,
          static_cast<std::int64_t>((key >> (2 * kKeyBits)) & mask) - kCoordBias};
}

// floor(v * inv_cell) clamped to the key range; NaN maps to the lowest cell. (Truncation
// plus a correction instead of std::floor, which is a library call without SSE4.1.)
inline std::int64_t CoordOf(float v, float inv_cell) {
  const double x = static_cast<double>(v) * inv_cell;
  if (!(x >= static_cast<double>(kCoordMin))) return kCoordMin;
  if (x >= static_cast<double>(kCoordMax) + 1.0) return kCoordMax;
  const std::int64_t t = static_cast<std::int64_t>(x);
  return t - static_cast<std::int64_t>(static_cast<double>(t) > x);
}

}  // namespace scanclean::grid_cells

#endif  // SCANCLEAN_SERVER_CORE_GRID_CELLS_H_
