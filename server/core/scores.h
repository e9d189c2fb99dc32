// Per-point scores in [0, 1] (the outlier criteria of paper §5.3): their 16-bit fixed point for
// transport, and the cuts that pick the points to remove, by threshold or by percentage. The
// server's outlier removal and a client previewing it from the transported scores cut alike.
#ifndef SCANCLEAN_SERVER_CORE_SCORES_H_
#define SCANCLEAN_SERVER_CORE_SCORES_H_

#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "server/core/types.h"

namespace scanclean {

// Scores in [0, 1] to 16-bit fixed point for preview transport: round(clamp(x, 0, 1) * 65535);
// NaN maps to 0. DequantizeScore is the inverse (q / 65535).
std::vector<std::uint16_t> QuantizeScores(std::span<const float> scores);
inline float DequantizeScore(std::uint16_t q) { return static_cast<float>(q) / 65535.0f; }

// round(percent / 100 * n), halves away from zero, clamped to [0, n].
std::size_t PercentCount(double percent, std::size_t n);

// Of `ids` (distinct; `ids[i]` has score `scores[i]`, the first min of both sizes count), the
// `count` with the highest scores, ties by lower id, a NaN score ranking as -1; ascending.
// Cost: a few linear passes, no comparison sort: the cut score is found by a two-level radix
// histogram of the scores' order-preserving bit patterns, and the ids are emitted in
// ascending order through a bitmap over the id range (a sort of the selected ids when the ids
// are too sparse for one). Single-threaded, deterministic.
std::vector<PointId> TopScoredIds(std::span<const PointId> ids, std::span<const float> scores,
                                  std::size_t count);
// Of the same, every id with score > threshold (NaN never), ascending.
std::vector<PointId> IdsScoredAbove(std::span<const PointId> ids, std::span<const float> scores,
                                    float threshold);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_SCORES_H_
