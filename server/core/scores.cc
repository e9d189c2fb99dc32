#include "server/core/scores.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <limits>

namespace scanclean {
namespace {

// The id bitmap is used while the id range spans at most this many bits per entry (plus a
// constant): its scan then costs no more than a pass over the entries.
constexpr std::uint64_t kMaxBitsPerId = 32;
// Buckets of one radix level: 16 bits of the key.
constexpr std::size_t kBuckets = 1u << 16;

// An unsigned key ordered like the score, with NaN ranked as -1 and -0 as +0: a larger key
// is a higher score, equal keys are equal scores.
inline std::uint32_t OrderKey(float x) {
  x = std::isnan(x) ? -1.0f : x;
  x = x == 0.0f ? 0.0f : x;
  const std::uint32_t bits = std::bit_cast<std::uint32_t>(x);
  return (bits & 0x80000000u) != 0 ? ~bits : (bits | 0x80000000u);
}

// The ids[i] with selected(i), ascending. Through a bitmap over the id range when the ids are
// dense enough (one pass setting bits without branches, one scan of the words); else, or
// when two entries share an id (fewer bits than selections), through a sort.
template <typename Selected>
std::vector<PointId> AscendingSelected(std::span<const PointId> ids, Selected selected) {
  const std::size_t n = ids.size();
  std::vector<PointId> out;
  if (n == 0) return out;
  PointId lo = ids[0], hi = ids[0];
  for (PointId id : ids) {
    lo = std::min(lo, id);
    hi = std::max(hi, id);
  }
  const std::uint64_t range = std::uint64_t{hi} - lo + 1;
  if (range <= kMaxBitsPerId * n + 4096) {
    std::vector<std::uint64_t> bits((range + 63) / 64, 0);
    std::size_t taken = 0;
    for (std::size_t i = 0; i < n; ++i) {
      const bool take = selected(i);
      const std::uint32_t offset = ids[i] - lo;
      bits[offset >> 6] |= std::uint64_t{take} << (offset & 63);
      taken += take ? 1 : 0;
    }
    out.resize(taken);
    std::size_t at = 0;  // never exceeds `taken`: a bit stands for at least one selection
    for (std::size_t w = 0; w < bits.size(); ++w) {
      for (std::uint64_t word = bits[w]; word != 0; word &= word - 1) {
        out[at++] = lo + static_cast<PointId>(w * 64 + std::countr_zero(word));
      }
    }
    if (at == taken) return out;
    out.clear();
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (selected(i)) out.push_back(ids[i]);
  }
  std::sort(out.begin(), out.end());
  return out;
}

// Index of the highest bucket at which the running count from the top reaches `count`
// (1 <= count <= total of `hist`); `*above` receives the count of the buckets above it.
std::size_t BucketOfRank(const std::vector<std::uint32_t>& hist, std::size_t count,
                         std::size_t* above) {
  std::size_t acc = 0;
  for (std::size_t b = hist.size(); b-- > 0;) {
    if (acc + hist[b] >= count) {
      *above = acc;
      return b;
    }
    acc += hist[b];
  }
  *above = acc;
  return 0;  // not reached for a valid count
}

std::vector<PointId> SelectPercent(std::span<const PointId> ids, std::span<const float> combined,
                                   std::size_t count) {
  const std::size_t n = ids.size();
  if (count == 0) return {};
  if (count == n) return AscendingSelected(ids, [](std::size_t) { return true; });

  // The key of the count-th highest entry, 16 bits at a time.
  std::vector<std::uint32_t> keys(n);
  std::vector<std::uint32_t> hist(kBuckets, 0);
  for (std::size_t i = 0; i < n; ++i) {
    keys[i] = OrderKey(combined[i]);
    ++hist[keys[i] >> 16];
  }
  std::size_t above = 0;
  const std::uint32_t high = static_cast<std::uint32_t>(BucketOfRank(hist, count, &above));
  std::fill(hist.begin(), hist.end(), 0u);
  for (std::size_t i = 0; i < n; ++i) {
    if ((keys[i] >> 16) == high) ++hist[keys[i] & 0xffffu];
  }
  std::size_t above_low = 0;
  const std::uint32_t low =
      static_cast<std::uint32_t>(BucketOfRank(hist, count - above, &above_low));
  const std::uint32_t cut = high << 16 | low;
  // Every key above `cut` goes; of the entries scoring exactly `cut`, the lowest ids.
  const std::size_t ties_taken = count - above - above_low;
  PointId last_tie = std::numeric_limits<PointId>::max();
  if (ties_taken < hist[low]) {
    std::vector<PointId> ties;
    ties.reserve(hist[low]);
    for (std::size_t i = 0; i < n; ++i) {
      if (keys[i] == cut) ties.push_back(ids[i]);
    }
    std::nth_element(ties.begin(), ties.begin() + (ties_taken - 1), ties.end());
    last_tie = ties[ties_taken - 1];
  }
  return AscendingSelected(
      ids, [&](std::size_t i) { return keys[i] > cut || (keys[i] == cut && ids[i] <= last_tie); });
}

}  // namespace

std::vector<std::uint16_t> QuantizeScores(std::span<const float> scores) {
  std::vector<std::uint16_t> out(scores.size());
  const float* in = scores.data();
  std::uint16_t* q = out.data();
  for (std::size_t i = 0; i < scores.size(); ++i) {
    const float x = in[i];
    const float c = x > 0.0f ? std::min(x, 1.0f) : 0.0f;  // NaN fails x > 0: 0
    // lround of the float product, branch-free: in double, p + 0.5 is exact and truncation
    // of a non-negative value is floor, which rounds halves up (away from zero).
    const float p = c * 65535.0f;
    q[i] = static_cast<std::uint16_t>(static_cast<std::int32_t>(static_cast<double>(p) + 0.5));
  }
  return out;
}

std::size_t PercentCount(double percent, std::size_t n) {
  const double want = std::round(percent / 100.0 * static_cast<double>(n));
  return want <= 0.0 ? 0 : std::min(n, static_cast<std::size_t>(want));
}

std::vector<PointId> TopScoredIds(std::span<const PointId> ids, std::span<const float> scores,
                                  std::size_t count) {
  const std::size_t n = std::min(ids.size(), scores.size());
  return SelectPercent(ids.first(n), scores.first(n), std::min(count, n));
}

std::vector<PointId> IdsScoredAbove(std::span<const PointId> ids, std::span<const float> scores,
                                    float threshold) {
  const std::size_t n = std::min(ids.size(), scores.size());
  ids = ids.first(n);
  return AscendingSelected(ids, [&](std::size_t i) { return scores[i] > threshold; });
}

}  // namespace scanclean
