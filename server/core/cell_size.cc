#include "server/core/cell_size.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <span>
#include <utility>
#include <vector>

#include "absl/container/flat_hash_map.h"
#include "server/core/grid_cells.h"
#include "server/core/kd_index.h"

namespace scanclean {
namespace {

using grid_cells::kKeyBits;

constexpr std::uint32_t kNone = std::numeric_limits<std::uint32_t>::max();
constexpr float kInfinity = std::numeric_limits<float>::infinity();

// Finds, for a few sample points, the exact distance to their nearest neighbour at a positive
// distance, visiting every point of the set only a few times and without a spatial index over
// all of them. Each sample has a search cell edge c (a power of two times a first guess); a
// round indexes the 3x3x3 block of cells of edge c around each pending sample in a small hash
// map, makes one pass over all points to collect those falling into such a block, and then
// checks each sample against its block: a neighbour at distance d <= c is exact (every point
// within c lies in the block); none means c doubles; a block too crowded to scan means c
// halves (unless that level is known to hold nothing, then the block is scanned anyway).
class NearestSpacing {
 public:
  NearestSpacing(const PointSet& set, const Eigen::AlignedBox3f& bounds)
      : set_(set), min_(bounds.min().cast<double>()), extent_(bounds.sizes().maxCoeff()) {
    // Search cells never get finer than extent / 2^20, so block coordinates fit 21 bits.
    search_min_ = extent_ / static_cast<float>(std::int64_t{1} << (kKeyBits - 1));
  }

  // Nearest positive distance of each of `samples` (negative when a sample has none).
  std::vector<float> Run(std::span<const Slot> samples, float first_cell) {
    first_cell_ = first_cell;
    std::vector<Sample> state(samples.size());
    for (std::size_t i = 0; i < samples.size(); ++i) state[i].slot = samples[i];
    std::vector<std::uint32_t> pending;
    for (int round = 0; round <= kMaxRounds; ++round) {
      pending.clear();
      for (std::uint32_t i = 0; i < state.size(); ++i) {
        if (state[i].result == Result::kPending) pending.push_back(i);
      }
      if (pending.empty() || round == kMaxRounds) break;
      RunRound(&state, pending);
    }
    // Whatever the rounds did not settle (rare: extreme gaps in density) is scanned in full.
    const auto positions = set_.positions();
    for (std::uint32_t i : pending) {
      Sample& sample = state[i];
      const Eigen::Vector3f& p = positions[sample.slot];
      float best = kInfinity;
      for (Slot s = 0; s < set_.slot_count(); ++s) {
        if (!set_.is_live(s)) continue;
        const float d2 = (positions[s] - p).squaredNorm();
        if (d2 > 0.0f && d2 < best) best = d2;  // false for NaN
      }
      sample.result = best < kInfinity ? Result::kFound : Result::kNoNeighbour;
      sample.distance = std::sqrt(best);
    }
    std::vector<float> out(state.size(), -1.0f);
    for (std::size_t i = 0; i < state.size(); ++i) {
      if (state[i].result == Result::kFound) out[i] = state[i].distance;
    }
    return out;
  }

 private:
  static constexpr int kMaxRounds = 12;
  // Levels skipped when a block holds nothing but the sample (and its duplicates).
  static constexpr int kEmptyBlockJump = 4;
  // Blocks with more points than this are searched at a finer level instead.
  static constexpr std::size_t kMaxBlockPoints = 4096;
  static constexpr int kFilterBits = 20;
  enum class Result { kPending, kFound, kNoNeighbour };

  struct Sample {
    Slot slot = kNoSlot;
    int level = 0;
    int known_empty = std::numeric_limits<int>::min();  // levels <= this hold no neighbour
    int crowded = std::numeric_limits<int>::max();      // levels >= this overflowed
    bool scan_anyway = false;
    Result result = Result::kPending;
    float distance = 0.0f;
  };

  float CellOf(int level) const {
    const float cell = std::ldexp(first_cell_, level);
    return std::clamp(cell, search_min_, extent_);
  }

  std::array<std::int64_t, 3> BlockCoords(const Eigen::Vector3f& p, double inv_cell) const {
    std::array<std::int64_t, 3> c;
    constexpr double kMax = static_cast<double>((std::int64_t{1} << kKeyBits) - 1);
    for (int a = 0; a < 3; ++a) {
      // p >= min_ (both floats, the difference is exact), so truncation is floor.
      const double v = (static_cast<double>(p[a]) - min_[a]) * inv_cell;
      c[a] = static_cast<std::int64_t>(std::clamp(v, 0.0, kMax));
    }
    return c;
  }

  static std::uint64_t Pack(const std::array<std::int64_t, 3>& c) {
    return static_cast<std::uint64_t>(c[0]) | (static_cast<std::uint64_t>(c[1]) << kKeyBits) |
           (static_cast<std::uint64_t>(c[2]) << (2 * kKeyBits));
  }

  static std::size_t FilterIndex(std::uint64_t key, std::size_t level_index) {
    const std::uint64_t h =
        (key + 0x632be59bd9b4e019ull * (level_index + 1)) * 0x9e3779b97f4a7c15ull;
    return static_cast<std::size_t>(h >> (64 - kFilterBits));
  }

  void RunRound(std::vector<Sample>* state, std::span<const std::uint32_t> pending) {
    const auto positions = set_.positions();
    // The levels searched this round, each with its map from block cell to bucket.
    struct Level {
      int level;
      double inv_cell;
      absl::flat_hash_map<std::uint64_t, std::uint32_t> bucket_of_key;
    };
    std::vector<Level> levels;
    std::vector<bool> filter(std::size_t{1} << kFilterBits, false);
    std::vector<std::uint32_t> blocks(pending.size() * 27, kNone);
    std::uint32_t bucket_count = 0;
    for (std::size_t i = 0; i < pending.size(); ++i) {
      const Sample& sample = (*state)[pending[i]];
      std::size_t li = 0;
      while (li < levels.size() && levels[li].level != sample.level) ++li;
      if (li == levels.size())
        levels.push_back(Level{sample.level, 1.0 / CellOf(sample.level), {}});
      Level& level = levels[li];
      const auto center = BlockCoords(positions[sample.slot], level.inv_cell);
      int k = 0;
      for (int dz = -1; dz <= 1; ++dz) {
        for (int dy = -1; dy <= 1; ++dy) {
          for (int dx = -1; dx <= 1; ++dx, ++k) {
            const std::array<std::int64_t, 3> c{center[0] + dx, center[1] + dy, center[2] + dz};
            if (c[0] < 0 || c[1] < 0 || c[2] < 0) continue;
            const std::uint64_t key = Pack(c);
            auto [it, inserted] = level.bucket_of_key.try_emplace(key, bucket_count);
            if (inserted) {
              ++bucket_count;
              filter[FilterIndex(key, li)] = true;
            }
            blocks[i * 27 + k] = it->second;
          }
        }
      }
    }

    // One pass over every point: which buckets do they fall into?
    std::vector<std::uint32_t> counts(bucket_count, 0);
    std::vector<std::pair<std::uint32_t, Slot>> hits;
    for (Slot s = 0; s < set_.slot_count(); ++s) {
      if (!set_.is_live(s)) continue;
      const Eigen::Vector3f& p = positions[s];
      if (!p.allFinite()) continue;
      for (std::size_t li = 0; li < levels.size(); ++li) {
        const std::uint64_t key = Pack(BlockCoords(p, levels[li].inv_cell));
        if (!filter[FilterIndex(key, li)]) continue;
        const auto it = levels[li].bucket_of_key.find(key);
        if (it == levels[li].bucket_of_key.end()) continue;
        ++counts[it->second];
        hits.emplace_back(it->second, s);
      }
    }
    // Group the hits by bucket.
    std::vector<std::uint32_t> begin(bucket_count + 1, 0);
    for (std::uint32_t b = 0; b < bucket_count; ++b) begin[b + 1] = begin[b] + counts[b];
    std::vector<Slot> members(hits.size());
    {
      std::vector<std::uint32_t> fill(begin.begin(), begin.end() - 1);
      for (const auto& [bucket, slot] : hits) members[fill[bucket]++] = slot;
    }

    for (std::size_t i = 0; i < pending.size(); ++i) {
      Sample& sample = (*state)[pending[i]];
      const float cell = CellOf(sample.level);
      const bool covers_all = cell >= extent_;
      std::size_t total = 0;
      for (int k = 0; k < 27; ++k) {
        if (blocks[i * 27 + k] != kNone) total += counts[blocks[i * 27 + k]];
      }
      if (total > kMaxBlockPoints && !sample.scan_anyway && !covers_all) {
        sample.crowded = sample.level;
        if (sample.level - 1 > sample.known_empty && CellOf(sample.level - 1) < cell) {
          --sample.level;
          continue;
        }
        // The finer level holds nothing (or there is none): scan this crowded block.
      }
      const Eigen::Vector3f& p = positions[sample.slot];
      float best = kInfinity;
      for (int k = 0; k < 27; ++k) {
        const std::uint32_t b = blocks[i * 27 + k];
        if (b == kNone) continue;
        for (std::uint32_t j = begin[b]; j < begin[b + 1]; ++j) {
          const float d2 = (positions[members[j]] - p).squaredNorm();
          if (d2 > 0.0f && d2 < best) best = d2;
        }
      }
      const float d = std::sqrt(best);
      if (best < kInfinity && (covers_all || d <= cell * (1.0f - 1e-4f))) {
        sample.result = Result::kFound;
        sample.distance = d;
        continue;
      }
      if (covers_all) {
        sample.result = Result::kNoNeighbour;  // no other position anywhere
        continue;
      }
      // Nothing within `cell`: go coarser, in a jump when the block is empty, but never onto
      // a level known to be crowded (that one is then scanned anyway).
      sample.known_empty = sample.level;
      const int step = best < kInfinity ? 1 : kEmptyBlockJump;
      sample.level = std::min(sample.level + step, sample.crowded);
      sample.scan_anyway = sample.level >= sample.crowded;
    }
  }

  const PointSet& set_;
  const Eigen::Vector3d min_;
  const float extent_;
  float search_min_ = 0.0f;
  float first_cell_ = 1.0f;
};

}  // namespace

float EstimateCellSize(const PointSet& set, int samples) {
  constexpr float kFallback = 1.0f;
  if (set.size() < 2) return kFallback;
  const auto positions = set.positions();
  Eigen::AlignedBox3f bounds;
  std::size_t finite = 0;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (!set.is_live(s) || !positions[s].allFinite()) continue;
    bounds.extend(positions[s]);
    ++finite;
  }
  if (finite < 2) return kFallback;
  const float extent = bounds.sizes().maxCoeff();
  if (!(extent > 0.0f) || !std::isfinite(extent)) return kFallback;

  // Evenly strided candidates over the finite live points, in slot order.
  const std::size_t wanted = static_cast<std::size_t>(std::max(1, samples));
  const std::size_t stride = std::max<std::size_t>(1, finite / wanted);
  std::vector<Slot> candidates;
  candidates.reserve(finite / stride + 1);
  std::size_t index = 0;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (!set.is_live(s) || !positions[s].allFinite()) continue;
    if (index++ % stride == 0) candidates.push_back(s);
  }

  // First guess of the spacing: the candidates' spacing among themselves, scaled to the full
  // density as on a surface (spacing ~ 1/sqrt(density)). The search corrects a wrong guess.
  float first_cell = extent / std::sqrt(static_cast<float>(finite));
  if (candidates.size() >= 2) {
    KdIndex index_of_candidates;
    if (index_of_candidates.Build(set, candidates).ok()) {
      std::vector<float> among;
      std::vector<Neighbor> nn;
      for (Slot s : candidates) {
        index_of_candidates.Knn(positions[s], 8, &nn);
        for (const Neighbor& m : nn) {
          if (m.dist2 > 0.0f) {
            among.push_back(std::sqrt(m.dist2));
            break;
          }
        }
      }
      if (!among.empty()) {
        auto mid = among.begin() + among.size() / 2;
        std::nth_element(among.begin(), mid, among.end());
        const float scaled =
            3.0f * *mid *
            std::sqrt(static_cast<float>(candidates.size()) / static_cast<float>(finite));
        if (scaled > 0.0f && std::isfinite(scaled)) first_cell = scaled;
      }
    }
  }

  NearestSpacing search(set, bounds);
  const std::vector<float> nearest = search.Run(candidates, first_cell);
  // The first `wanted` candidates (in slot order) that have a neighbour at a positive distance.
  std::vector<float> spacing;
  spacing.reserve(wanted);
  for (float d : nearest) {
    if (spacing.size() == wanted) break;
    if (d > 0.0f) spacing.push_back(d);
  }
  if (spacing.empty()) return kFallback;
  auto mid = spacing.begin() + spacing.size() / 2;
  std::nth_element(spacing.begin(), mid, spacing.end());
  const float cell = kCellSizeFactor * *mid;
  const float min_cell = extent / static_cast<float>(std::int64_t{1} << kKeyBits);
  if (!std::isfinite(cell) || !(cell > 0.0f)) return kFallback;
  return std::max(cell, min_cell);
}

}  // namespace scanclean
