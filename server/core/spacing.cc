#include "server/core/spacing.h"

#include <cmath>
#include <numbers>
#include <vector>

#include "server/core/parallel.h"

namespace scanclean {
namespace {

// Neighbours of the k-neighbourhood spacing estimate (the splat-radius default).
constexpr int kSpacingK = 8;
// Points per parallel block; cancellation is polled once per block.
constexpr std::size_t kBlock = 256;

}  // namespace

std::optional<double> EstimateSampleSpacing(const PointSet& points, const HashGrid& grid,
                                            std::span<const Slot> slots, int threads,
                                            const Interrupter* interrupter) {
  const auto positions = points.positions();
  std::vector<double> area(slots.size(), -1.0);
  const float reach = grid.cell_size();
  const bool finished =
      ParallelFor(slots.size(), kBlock, threads, interrupter, [&](std::size_t b, std::size_t e) {
        std::vector<Neighbor> found;
        for (std::size_t i = b; i != e; ++i) {
          grid.KnnSearch(points, positions[slots[i]], kSpacingK + 1, reach, &found);
          int count = 0;
          float last = 0.0f;
          for (const Neighbor& n : found) {
            if (n.slot == slots[i]) continue;
            if (count == kSpacingK) break;
            ++count;
            last = n.dist2;
          }
          if (count > 0 && last > 0.0f) {
            area[i] = std::numbers::pi * static_cast<double>(last) / count;
          }
        }
      });
  if (!finished) return std::nullopt;
  double sum = 0.0;
  std::size_t defined = 0;
  for (double a : area) {
    if (a > 0.0) {
      sum += a;
      ++defined;
    }
  }
  return defined == 0 ? 0.0 : std::sqrt(sum / static_cast<double>(defined));
}

}  // namespace scanclean
