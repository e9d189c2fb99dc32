// The one radix sort of the code base: a stable LSD sort by a bit field of a key, shared by the
// kernels that order work (cells, Morton codes, ranked values, with the element index in the
// low word) and by the slot lists of tools.
#ifndef SCANCLEAN_SERVER_CORE_RADIX_SORT_H_
#define SCANCLEAN_SERVER_CORE_RADIX_SORT_H_

#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <utility>
#include <vector>

#include "server/core/types.h"

namespace scanclean {

// Sorts `items` stably by the bits [first_bit, first_bit + bits) of key(item) (a std::uint64_t):
// a least-significant-digit radix sort of 11-bit digits, O(n). One pass over the items counts
// every digit; a digit that every item shares needs no scatter pass and is skipped; the scratch
// buffer is left uninitialised (zeroing memory that is overwritten anyway costs as much as a
// pass). The digits cover whole multiples of 11 bits, so key bits just above the field should
// be zero (they would be sorted by too). At most 2^32 - 1 items.
template <typename Item, typename KeyFn>
void RadixSortByBits(std::vector<Item>* items, int first_bit, int bits, KeyFn&& key) {
  constexpr int kDigitBits = 11;
  constexpr std::size_t kBuckets = std::size_t{1} << kDigitBits;
  const std::size_t n = items->size();
  if (n < 2 || bits <= 0) return;
  const int digits = (bits + kDigitBits - 1) / kDigitBits;
  std::vector<std::array<std::uint32_t, kBuckets>> count(static_cast<std::size_t>(digits));
  for (const Item& item : *items) {
    const std::uint64_t k = static_cast<std::uint64_t>(key(item)) >> first_bit;
    for (int d = 0; d < digits; ++d) ++count[d][(k >> (kDigitBits * d)) & (kBuckets - 1)];
  }
  std::unique_ptr<Item[]> scratch;
  Item* from = items->data();
  Item* to = nullptr;
  for (int d = 0; d < digits; ++d) {
    const int shift = first_bit + kDigitBits * d;
    auto digit = [&](const Item& item) {
      return (static_cast<std::uint64_t>(key(item)) >> shift) & (kBuckets - 1);
    };
    std::array<std::uint32_t, kBuckets>& c = count[d];
    if (c[digit(from[0])] == n) continue;  // every item has this digit: the order stays
    if (to == nullptr) {
      scratch.reset(new Item[n]);
      to = scratch.get();
    }
    std::uint32_t total = 0;
    for (std::uint32_t& v : c) total += std::exchange(v, total);
    for (std::size_t i = 0; i < n; ++i) to[c[digit(from[i])]++] = from[i];
    std::swap(from, to);
  }
  if (from != items->data()) std::copy(from, from + n, items->data());
}

// Sorts `keys` by their high 32 bits, keeping the order of equal ones (RadixSortByBits). For
// keys (value << 32 | index) built in index order, ties stay in index order.
void SortByHighWord(std::vector<std::uint64_t>* keys);

// Sorts `slots` ascending: RadixSortByBits over as many bits as the largest slot needs for long
// lists, std::sort for short ones.
void SortSlots(std::vector<Slot>* slots);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_RADIX_SORT_H_
