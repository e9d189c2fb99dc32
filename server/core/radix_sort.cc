#include "server/core/radix_sort.h"

#include <algorithm>
#include <bit>

namespace scanclean {

void SortByHighWord(std::vector<std::uint64_t>* keys) {
  RadixSortByBits(keys, 32, 32, [](std::uint64_t key) { return key; });
}

void SortSlots(std::vector<Slot>* slots) {
  // Below this length std::sort is faster than the radix sort's histograms.
  constexpr std::size_t kShort = 1024;
  if (slots->size() < kShort) {
    std::sort(slots->begin(), slots->end());
    return;
  }
  Slot largest = 0;
  for (Slot s : *slots) largest = std::max(largest, s);
  RadixSortByBits(slots, 0, std::bit_width(largest), [](Slot s) { return std::uint64_t{s}; });
}

}  // namespace scanclean
