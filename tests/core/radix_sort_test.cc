#include "server/core/radix_sort.h"

#include <algorithm>
#include <cstdint>
#include <random>
#include <utility>
#include <vector>

#include "gtest/gtest.h"

namespace scanclean {
namespace {

// Against std::stable_sort by the high word, with many ties (the low word is the index, so a
// tie broken out of order shows). The ranges and steps leave one, two or none of the three
// 11-bit digits the same in every key (the sort skips those passes).
TEST(RadixSortTest, SortsByTheHighWordStably) {
  std::mt19937_64 rng(5);
  for (std::size_t n : {0u, 1u, 2u, 100u, 5000u, 70000u}) {
    for (auto [range, step] : {std::pair<std::uint64_t, std::uint64_t>{3, 1},
                               {std::uint64_t{1} << 20, 1},
                               {std::uint64_t{1} << 32, 1},
                               {std::uint64_t{1} << 10, std::uint64_t{1} << 11},
                               {std::uint64_t{1} << 10, std::uint64_t{1} << 22}}) {
      std::vector<std::uint64_t> keys(n);
      for (std::size_t i = 0; i < n; ++i) keys[i] = (rng() % range * step) << 32 | i;
      std::vector<std::uint64_t> expected = keys;
      std::stable_sort(expected.begin(), expected.end(),
                       [](std::uint64_t a, std::uint64_t b) { return (a >> 32) < (b >> 32); });
      SortByHighWord(&keys);
      ASSERT_EQ(keys, expected) << n << " keys below " << range;
    }
  }
}

}  // namespace
}  // namespace scanclean
