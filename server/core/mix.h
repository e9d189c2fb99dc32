// The one mixing hash of the code base: SplitMix64 (Steele, Lea and Flood, "Fast splittable
// pseudorandom number generators", OOPSLA 2014), for seeds and directions that must follow
// from ids or parameters deterministically.
#ifndef SCANCLEAN_SERVER_CORE_MIX_H_
#define SCANCLEAN_SERVER_CORE_MIX_H_

#include <cstdint>

namespace scanclean {

// One SplitMix64 step of `x`: the golden-ratio increment, then the variant-13 finaliser; a
// bijection of the 64-bit words whose output bits each depend on every input bit.
inline std::uint64_t SplitMix64(std::uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_MIX_H_
