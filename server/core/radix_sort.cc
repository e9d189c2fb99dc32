#include "server/core/radix_sort.h"

#include <algorithm>
#include <cstddef>
#include <utility>

namespace scanclean {

void SortByHighWord(std::vector<std::uint64_t>* keys) {
  constexpr int kDigit = 11;
  constexpr std::size_t kBuckets = std::size_t{1} << kDigit;
  std::vector<std::uint64_t> scratch(keys->size());
  std::vector<std::uint32_t> count(kBuckets);
  for (int shift = 32; shift < 64; shift += kDigit) {
    std::fill(count.begin(), count.end(), 0u);
    for (std::uint64_t key : *keys) ++count[(key >> shift) & (kBuckets - 1)];
    std::uint32_t total = 0;
    for (std::uint32_t& c : count) total += std::exchange(c, total);
    for (std::uint64_t key : *keys) scratch[count[(key >> shift) & (kBuckets - 1)]++] = key;
    keys->swap(scratch);
  }
}

}  // namespace scanclean
