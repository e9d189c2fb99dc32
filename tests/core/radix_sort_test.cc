#include "server/core/radix_sort.h"

#include <algorithm>
#include <cstdint>
#include <limits>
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

// SortSlots sorts like std::sort: short lists, and long ones (the radix sort) with one, two
// and three 11-bit digits, duplicates included.
TEST(RadixSortTest, SortSlotsMatchesStdSort) {
  std::mt19937 rng(11);
  for (std::size_t size : {0u, 1u, 100u, 1023u, 1024u, 5000u}) {
    for (Slot largest : {Slot{2047}, Slot{4000000}, std::numeric_limits<Slot>::max()}) {
      std::uniform_int_distribution<Slot> uni(0, largest);
      std::vector<Slot> slots(size);
      for (Slot& s : slots) s = uni(rng);
      if (size > 1) slots[size / 2] = slots[0];
      std::vector<Slot> expected = slots;
      std::sort(expected.begin(), expected.end());
      SortSlots(&slots);
      EXPECT_EQ(slots, expected) << size << " " << largest;
    }
  }
}

// RadixSortByBits on a field in the middle of the key and on a struct (the form the spatial slot
// order uses), against std::stable_sort.
TEST(RadixSortTest, SortsStructsByABitFieldStably) {
  struct Keyed {
    std::uint64_t code;
    std::uint32_t index;
  };
  std::mt19937_64 rng(9);
  for (int bits : {1, 11, 12, 33, 63}) {
    std::vector<Keyed> items(3000);
    for (std::uint32_t i = 0; i < items.size(); ++i) {
      items[i] = {(rng() & ((std::uint64_t{1} << bits) - 1)) >> (bits > 20 ? 7 : 0), i};
    }
    std::vector<Keyed> expected = items;
    std::stable_sort(expected.begin(), expected.end(),
                     [](const Keyed& a, const Keyed& b) { return a.code < b.code; });
    RadixSortByBits(&items, 0, bits, [](const Keyed& k) { return k.code; });
    for (std::size_t i = 0; i < items.size(); ++i) {
      ASSERT_EQ(items[i].code, expected[i].code) << bits << " bits, item " << i;
      ASSERT_EQ(items[i].index, expected[i].index) << bits << " bits, item " << i;
    }
  }
}

}  // namespace
}  // namespace scanclean
