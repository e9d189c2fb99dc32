#include "server/core/radix_sort.h"

#include <array>
#include <cstddef>
#include <utility>

namespace scanclean {

void SortByHighWord(std::vector<std::uint64_t>* keys) {
  constexpr int kDigit = 11;
  constexpr int kDigits = 3;  // 33 bits cover the high word
  constexpr std::size_t kBuckets = std::size_t{1} << kDigit;
  const std::size_t n = keys->size();
  if (n < 2) return;
  // Every digit's histogram in one pass over the keys.
  std::vector<std::array<std::uint32_t, kBuckets>> count(kDigits);
  for (auto& c : count) c.fill(0u);
  for (std::uint64_t key : *keys) {
    for (int d = 0; d < kDigits; ++d) ++count[d][(key >> (32 + kDigit * d)) & (kBuckets - 1)];
  }
  std::vector<std::uint64_t> scratch;
  for (int d = 0; d < kDigits; ++d) {
    const int shift = 32 + kDigit * d;
    // A digit that every key shares (e.g. the top digits of small cell indices) leaves the
    // order as it is: its pass is skipped.
    if (count[d][((*keys)[0] >> shift) & (kBuckets - 1)] == n) continue;
    std::uint32_t total = 0;
    for (std::uint32_t& c : count[d]) total += std::exchange(c, total);
    scratch.resize(n);
    for (std::uint64_t key : *keys) scratch[count[d][(key >> shift) & (kBuckets - 1)]++] = key;
    keys->swap(scratch);
  }
}

}  // namespace scanclean
