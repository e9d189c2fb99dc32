// A stable sort of 64-bit keys by their high 32 bits, shared by the kernels that order work
// (cells, Morton codes, ranked values) with the element index in the low word.
#ifndef SCANCLEAN_SERVER_CORE_RADIX_SORT_H_
#define SCANCLEAN_SERVER_CORE_RADIX_SORT_H_

#include <cstdint>
#include <vector>

namespace scanclean {

// Sorts `keys` by their high 32 bits, keeping the order of equal ones: an LSD radix sort of
// three 11-bit digits, O(n), with one pass for every digit's histogram and no scatter pass for
// a digit that all keys share. For keys (value << 32 | index) built in index order, ties stay
// in index order.
void SortByHighWord(std::vector<std::uint64_t>* keys);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_RADIX_SORT_H_
