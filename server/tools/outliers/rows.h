// Row tables of outlier classification (paper §5.3): finding a point's row among the scope's
// and the boundary's rows, membership in a row, the median noise of sets of rows, the spatial
// order of the work and the reach of a graph. Internal to the outliers tool.
#ifndef SCANCLEAN_SERVER_TOOLS_OUTLIERS_ROWS_H_
#define SCANCLEAN_SERVER_TOOLS_OUTLIERS_ROWS_H_

#include <Eigen/Core>
#include <algorithm>
#include <bit>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <vector>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "server/core/knn_graph.h"
#include "server/core/radix_sort.h"
#include "server/core/types.h"

namespace scanclean::outliers_internal {

// Row index meaning "no row" (RowFinder::Find).
constexpr std::uint32_t kNoRow = 0xffffffffu;

// Finds the row of a slot among the scope rows and the rows of the extra (boundary) points,
// and tells whether a row contains a given slot.
class RowFinder {
 public:
  RowFinder(std::size_t slot_count, std::span<const Slot> scope, const KnnGraph& scope_rows,
            std::span<const Slot> extra, const KnnGraph& extra_rows)
      : scope_(scope), scope_rows_(scope_rows), extra_(extra), extra_rows_(extra_rows) {
    const std::size_t rows = scope.size() + extra.size();
    if (rows * 8 >= slot_count) {
      dense_.assign(slot_count, kNoRow);
      for (std::size_t i = 0; i < scope.size(); ++i)
        dense_[scope[i]] = static_cast<std::uint32_t>(i);
      for (std::size_t i = 0; i < extra.size(); ++i) {
        dense_[extra[i]] = static_cast<std::uint32_t>(scope.size() + i);
      }
    }
  }

  // Combined row index (scope rows first, then extra rows), or kNoRow.
  std::uint32_t Find(Slot slot) const {
    if (!dense_.empty()) return slot < dense_.size() ? dense_[slot] : kNoRow;
    auto it = std::lower_bound(scope_.begin(), scope_.end(), slot);
    if (it != scope_.end() && *it == slot) return static_cast<std::uint32_t>(it - scope_.begin());
    it = std::lower_bound(extra_.begin(), extra_.end(), slot);
    if (it != extra_.end() && *it == slot) {
      return static_cast<std::uint32_t>(scope_.size() + (it - extra_.begin()));
    }
    return kNoRow;
  }

  std::span<const Slot> Row(std::uint32_t row) const {
    return row < scope_.size() ? scope_rows_.Neighbors(row)
                               : extra_rows_.Neighbors(row - scope_.size());
  }
  // The squared distance of the row's first member (its (l+1)-th nearest), +inf for none.
  float FirstDist2(std::uint32_t row) const {
    const std::span<const float> d2 =
        row < scope_.size() ? scope_rows_.Dist2(row) : extra_rows_.Dist2(row - scope_.size());
    return d2.empty() ? std::numeric_limits<float>::infinity() : d2.front();
  }

 private:
  std::span<const Slot> scope_;
  const KnnGraph& scope_rows_;
  std::span<const Slot> extra_;
  const KnnGraph& extra_rows_;
  std::vector<std::uint32_t> dense_;
};

// Whether `slot` is in `row`, without a branch per entry (four at a time with SSE2).
inline bool RowContains(std::span<const Slot> row, Slot slot) {
  std::size_t j = 0;
  bool found = false;
#if defined(__SSE2__)
  const __m128i key = _mm_set1_epi32(static_cast<int>(slot));
  __m128i hits = _mm_setzero_si128();
  for (; j + 4 <= row.size(); j += 4) {
    const __m128i four = _mm_loadu_si128(reinterpret_cast<const __m128i*>(row.data() + j));
    hits = _mm_or_si128(hits, _mm_cmpeq_epi32(four, key));
  }
  found = _mm_movemask_epi8(hits) != 0;
#endif
  for (; j < row.size(); ++j) found |= (row[j] == slot);
  return found;
}

// The median of the noise values of sets of rows (each row at most once per set), for many
// small sets over one table of rows. The rows are ranked once by value (ties by row); a set
// keeps a byte per rank, so that adding a row twice is a no-op, and its median comes from a
// bitmap of its distinct ranks by counting set bits (per block of words, then per word)
// instead of by selection (nth_element on the ~80 distinct rows of a consensus pool
// mispredicts most of its comparisons). The median of an even count is the mean of the two
// middle values, in double.
class RankedRowMedian {
 public:
  // `values[r]`: the value of row r.
  explicit RankedRowMedian(std::span<const float> values) {
    const std::size_t n = values.size();
    // Rows sorted by value: (value bits, row) ordered as the values are (they are never
    // negative nor NaN here), ties by row.
    std::vector<std::uint64_t> keys(n);
    for (std::size_t r = 0; r < n; ++r) {
      const float v = values[r] > 0.0f ? values[r] : 0.0f;
      keys[r] = std::uint64_t{std::bit_cast<std::uint32_t>(v)} << 32 | r;
    }
    SortByHighWord(&keys);
    rank_.resize(n);
    value_.resize(n);
    for (std::size_t i = 0; i < n; ++i) {
      const std::size_t r = static_cast<std::size_t>(keys[i] & 0xffffffffu);
      rank_[r] = static_cast<std::uint32_t>(i);
      value_[i] = values[r];
    }
    words_ = (n + 63) / 64;
    // Blocks of about sqrt(words) words, so that both scans stay short.
    block_shift_ = 0;
    while ((std::size_t{1} << (2 * block_shift_)) < words_) ++block_shift_;
  }

  // One set at a time per thread.
  class Set {
   public:
    // `max_adds`: a bound on the Add calls per set.
    Set(const RankedRowMedian& table, std::size_t max_adds)
        : table_(table),
          seen_(table.rank_.size(), 0),
          bits_(table.words_, 0),
          block_count_((table.words_ >> table.block_shift_) + 1, 0),
          distinct_(std::max<std::size_t>(max_adds, 1)) {}

    // Adds row `r` (no-op when present).
    void Add(std::uint32_t r) { AddEach(&r, 1); }

    // Adds `rows[0, count)`, skipping kNoRow entries. Branch-free on "already present" (most
    // rows of a pool recur): a byte per rank tells, and the bitmap over the ranks is set for
    // the distinct ones only, by TakeMedian.
    void AddEach(const std::uint32_t* rows, std::size_t count) {
      const std::uint32_t* rank_of = table_.rank_.data();
      std::uint8_t* seen = seen_.data();
      std::uint32_t* distinct = distinct_.data();
      std::size_t size = size_;
      for (std::size_t i = 0; i < count; ++i) {
        if (rows[i] == kNoRow) continue;
        const std::uint32_t rank = rank_of[rows[i]];
        distinct[size] = rank;
        size += seen[rank] ^ 1u;
        seen[rank] = 1;
      }
      size_ = size;
    }

    // The median of the values of the rows added (0 for none), then empties the set.
    double TakeMedian() {
      double m = 0.0;
      if (size_ > 0) {
        const int shift = 6 + table_.block_shift_;
        for (std::size_t i = 0; i < size_; ++i) {
          const std::uint32_t rank = distinct_[i];
          bits_[rank >> 6] |= std::uint64_t{1} << (rank & 63);
          ++block_count_[rank >> shift];
        }
        const std::size_t mid = size_ / 2;
        const double upper = table_.value_[Select(mid)];
        m = size_ % 2 != 0 ? upper
                           : 0.5 * (upper + static_cast<double>(table_.value_[Select(mid - 1)]));
        for (std::size_t i = 0; i < size_; ++i) {
          seen_[distinct_[i]] = 0;
          bits_[distinct_[i] >> 6] = 0;
          block_count_[distinct_[i] >> shift] = 0;
        }
      }
      size_ = 0;
      return m;
    }

   private:
    // The rank of the `index`-th smallest (0-based) rank in the set (index < size_).
    std::uint32_t Select(std::size_t index) const {
      std::size_t block = 0;
      while (index >= block_count_[block]) index -= block_count_[block++];
      std::size_t w = block << table_.block_shift_;
      for (;; ++w) {
        if (bits_[w] == 0) continue;  // most words of a block are empty (~80 ranks in a set)
        const std::size_t c = static_cast<std::size_t>(std::popcount(bits_[w]));
        if (index < c) break;
        index -= c;
      }
      std::uint64_t word = bits_[w];
      for (; index > 0; --index) word &= word - 1;
      return static_cast<std::uint32_t>(w * 64 + static_cast<std::size_t>(std::countr_zero(word)));
    }

    const RankedRowMedian& table_;
    std::vector<std::uint8_t> seen_;  // per rank: 1 when in the set
    std::vector<std::uint64_t> bits_;
    std::vector<std::uint32_t> block_count_;
    std::vector<std::uint32_t> distinct_;  // the ranks in the set (room for every Add)
    std::size_t size_ = 0;
  };

 private:
  std::vector<std::uint32_t> rank_;  // per row
  std::vector<float> value_;         // per rank
  std::size_t words_ = 0;
  int block_shift_ = 0;
};

// The rows in Morton (Z-curve) order of their positions (10 bits per axis over the rows' box,
// ties by row), so that consecutive points share most neighbours and their positions and
// graph rows stay in cache. Only changes the order of work, never a result.
std::vector<std::uint32_t> SpatialOrder(std::span<const Eigen::Vector3f> positions,
                                        std::span<const Slot> slots);

// The largest neighbour distance over the rows of `graph` whose query point is finite, or
// +inf when such a row is shorter than k (see OutlierScores::reach).
float GraphReach(const KnnGraph& graph, std::span<const Eigen::Vector3f> positions);

// Sorts `slots` ascending and drops repeats: through a bitmap over their range when it is
// at most 64 slots per entry (one pass setting bits, one scanning words), else by sorting.
void SortUniqueSlots(std::vector<Slot>* slots);

}  // namespace scanclean::outliers_internal

#endif  // SCANCLEAN_SERVER_TOOLS_OUTLIERS_ROWS_H_
