#include "server/core/mix.h"

#include <gtest/gtest.h>

#include <cstdint>

namespace scanclean {
namespace {

// The reference sequence of SplitMix64 seeded with 0 (state += golden ratio, then mixed):
// each value is SplitMix64 of the previous state.
TEST(MixTest, IsSplitMix64) {
  EXPECT_EQ(SplitMix64(0), 0xe220a8397b1dcdafULL);
  EXPECT_EQ(SplitMix64(0x9e3779b97f4a7c15ULL), 0x6e789e6aa1b965f4ULL);
  EXPECT_EQ(SplitMix64(0x3c6ef372fe94f82aULL), 0x06c45d188009454fULL);
}

}  // namespace
}  // namespace scanclean
