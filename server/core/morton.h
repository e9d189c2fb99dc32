// Z-order (Morton) codes: three unsigned coordinates of up to 21 bits each interleaved into one
// 63-bit key, x in the lowest bit of each triple, then y, then z. Sorting by the key orders
// cells (or quantised positions) along the Z curve, so that neighbours in space are mostly
// neighbours in the order; the tools use it to order work, never to change a result.
#ifndef SCANCLEAN_SERVER_CORE_MORTON_H_
#define SCANCLEAN_SERVER_CORE_MORTON_H_

#include <cstdint>

namespace scanclean {

// Spreads the low 21 bits of `v` to every third bit (bit i goes to bit 3i).
inline std::uint64_t SpreadBitsBy3(std::uint64_t v) {
  v &= 0x1fffffULL;
  v = (v | (v << 32)) & 0x1f00000000ffffULL;
  v = (v | (v << 16)) & 0x1f0000ff0000ffULL;
  v = (v | (v << 8)) & 0x100f00f00f00f00fULL;
  v = (v | (v << 4)) & 0x10c30c30c30c30c3ULL;
  v = (v | (v << 2)) & 0x1249249249249249ULL;
  return v;
}

// The Morton code of (x, y, z); bits above the 21st of each coordinate are ignored.
inline std::uint64_t MortonCode(std::uint64_t x, std::uint64_t y, std::uint64_t z) {
  return SpreadBitsBy3(x) | (SpreadBitsBy3(y) << 1) | (SpreadBitsBy3(z) << 2);
}

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_MORTON_H_
