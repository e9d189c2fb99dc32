#include "server/tools/outliers/graph.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <atomic>
#include <cmath>
#include <limits>
#include <vector>

#include "server/core/cell_size.h"
#include "server/tools/outliers/rows.h"

namespace scanclean::outliers_internal {
namespace {

// Rings scanned before a query is asked again with every ring allowed (a scattered outlier,
// whose row reaches far).
constexpr int kNearRings = 2;
// A grid whose cells had to grow beyond this factor of the row-sized cell (a few points far
// from the rest stretch the box) is not used.
constexpr float kMaxCellGrowth = 4.0f;
// Queries per parallel block; cancellation is polled once per block.
constexpr std::size_t kQueryBlock = 512;

}  // namespace

RowGrid::RowGrid(const PointSet& points, int wanted) : points_(points), wanted_(wanted) {
  const auto positions = points.positions();
  std::vector<Eigen::Vector3f> live;
  for (Slot s = 0; s < points.slot_count(); ++s) {
    if (!points.is_live(s) || !positions[s].allFinite()) continue;
    slots_.push_back(s);
    live.push_back(positions[s]);
  }
  if (slots_.empty()) return;
  // A cell of the session grid's edge holds about one row of 17 (hash_grid.h); longer rows
  // reach farther as the square root of their length on a surface.
  const float cell =
      EstimateCellSize(points) * std::sqrt(std::max(1.0f, static_cast<float>(wanted) / 17.0f));
  grid_.Build(live, cell);
  usable_ = grid_.size() == slots_.size() && grid_.cell() <= kMaxCellGrowth * cell;
}

absl::StatusOr<KnnGraph> RowGrid::Rows(std::span<const Slot> query_slots, int k, int skip,
                                       tbb::task_arena& arena,
                                       const Interrupter* interrupter) const {
  KnnGraph graph(k, skip, query_slots.size());
  const auto positions = points_.positions();
  const std::vector<std::uint32_t> order = SpatialOrder(positions, query_slots);
  const float magnitude = [&] {
    float m = 0.0f;
    for (Slot s : slots_) m = std::max(m, positions[s].cwiseAbs().maxCoeff());
    return m;
  }();
  std::atomic<bool> cancelled{false};
  arena.execute([&] {
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, order.size(), kQueryBlock),
                      [&](const tbb::blocked_range<std::size_t>& range) {
                        if (cancelled.load(std::memory_order_relaxed)) return;
                        if (WasCancelled(interrupter)) {
                          cancelled.store(true, std::memory_order_relaxed);
                          return;
                        }
                        std::vector<Neighbor> found;
                        found.reserve(static_cast<std::size_t>(wanted_));
                        // The previous query's list bounds this one's last distance by |p -
                        // previous| + its last distance (consecutive queries are close); a wrong
                        // bound only leaves the query unresolved, and it is asked again without
                        // one.
                        Eigen::Vector3f previous = Eigen::Vector3f::Zero();
                        float previous_reach = -1.0f;
                        for (std::size_t o = range.begin(); o != range.end(); ++o) {
                          const std::size_t row = order[o];
                          const Slot self = query_slots[row];
                          const Eigen::Vector3f& p = positions[self];
                          found.clear();
                          if (p.allFinite()) {
                            float bound = std::numeric_limits<float>::infinity();
                            if (previous_reach >= 0.0f) {
                              const double r = (static_cast<double>(previous_reach) +
                                                (p - previous).cast<double>().norm()) *
                                                   (1.0 + 1e-4) +
                                               1e-6 * static_cast<double>(magnitude);
                              bound = static_cast<float>(r * r);
                            }
                            previous_reach = -1.0f;
                            if (!grid_.Knn(p, wanted_, kNearRings, &found, bound)) {
                              grid_.Knn(p, wanted_, GridKnn::kAllRings, &found);
                            } else if (static_cast<int>(found.size()) == wanted_) {
                              previous = p;
                              previous_reach = std::sqrt(found.back().dist2);
                            }
                            for (Neighbor& nb : found) nb.slot = slots_[nb.slot];
                          }
                          graph.SetRow(row, self, &found);
                        }
                      });
  });
  if (cancelled.load() || WasCancelled(interrupter)) {
    return absl::CancelledError("kNN graph cancelled");
  }
  return graph;
}

}  // namespace scanclean::outliers_internal
