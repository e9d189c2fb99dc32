#include "server/core/morton.h"

#include <gtest/gtest.h>

#include <cstdint>
#include <random>

namespace scanclean {
namespace {

// Bit i of each coordinate lands at bit 3i + axis, against a bit-by-bit oracle.
TEST(MortonTest, InterleavesTheBitsOfEachAxis) {
  EXPECT_EQ(MortonCode(1, 0, 0), 1u);
  EXPECT_EQ(MortonCode(0, 1, 0), 2u);
  EXPECT_EQ(MortonCode(0, 0, 1), 4u);
  EXPECT_EQ(MortonCode(2, 0, 0), 8u);
  constexpr std::uint64_t kAll = (std::uint64_t{1} << 21) - 1;
  EXPECT_EQ(MortonCode(kAll, kAll, kAll), (std::uint64_t{1} << 63) - 1);
  EXPECT_EQ(MortonCode(kAll + 1, 0, 0), 0u);  // bits above the 21st are ignored
  std::mt19937_64 rng(7);
  for (int i = 0; i < 1000; ++i) {
    const std::uint64_t c[3] = {rng() & kAll, rng() & kAll, rng() & kAll};
    std::uint64_t expected = 0;
    for (int bit = 0; bit < 21; ++bit) {
      for (int axis = 0; axis < 3; ++axis) expected |= ((c[axis] >> bit) & 1u) << (3 * bit + axis);
    }
    EXPECT_EQ(MortonCode(c[0], c[1], c[2]), expected);
  }
}

}  // namespace
}  // namespace scanclean
