#include "server/tools/outliers/rows.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <Eigen/Geometry>
#include <limits>

#include "server/core/morton.h"

namespace scanclean::outliers_internal {

std::vector<std::uint32_t> SpatialOrder(std::span<const Eigen::Vector3f> positions,
                                        std::span<const Slot> slots) {
  Eigen::AlignedBox3f box;
  for (Slot s : slots) {
    if (positions[s].allFinite()) box.extend(positions[s]);
  }
  std::vector<std::uint64_t> keys(slots.size());
  const Eigen::Vector3f lo = box.isEmpty() ? Eigen::Vector3f::Zero() : box.min();
  const float extent = box.isEmpty() ? 0.0f : box.sizes().maxCoeff();
  constexpr float kCells = 1023.0f;
  const float scale = extent > 0.0f ? kCells / extent : 0.0f;
  tbb::parallel_for(
      tbb::blocked_range<std::size_t>(0, slots.size(), 1 << 14),
      [&](const tbb::blocked_range<std::size_t>& range) {
        for (std::size_t i = range.begin(); i != range.end(); ++i) {
          const Eigen::Vector3f& p = positions[slots[i]];
          std::uint64_t code = std::uint64_t{1} << 30;  // non-finite: last
          if (p.allFinite()) {
            const Eigen::Vector3f q = ((p - lo) * scale).cwiseMax(0.0f).cwiseMin(kCells);
            code = MortonCode(static_cast<std::uint64_t>(q.x()), static_cast<std::uint64_t>(q.y()),
                              static_cast<std::uint64_t>(q.z()));
          }
          keys[i] = code << 32 | i;
        }
      });
  SortByHighWord(&keys);
  std::vector<std::uint32_t> order(slots.size());
  for (std::size_t i = 0; i < keys.size(); ++i) {
    order[i] = static_cast<std::uint32_t>(keys[i] & 0xffffffffu);
  }
  return order;
}

float GraphReach(const KnnGraph& graph, std::span<const Eigen::Vector3f> positions) {
  float max_dist2 = 0.0f;
  for (std::size_t r = 0; r < graph.size(); ++r) {
    const int count = graph.Count(r);
    if (count < graph.k()) {
      if (positions[graph.query_slot(r)].allFinite()) return std::numeric_limits<float>::infinity();
      continue;
    }
    max_dist2 = std::max(max_dist2, graph.Dist2(r)[static_cast<std::size_t>(count) - 1]);
  }
  return std::sqrt(max_dist2);
}

void SortUniqueSlots(std::vector<Slot>* slots) {
  if (slots->empty()) return;
  const auto [lo_it, hi_it] = std::minmax_element(slots->begin(), slots->end());
  const Slot lo = *lo_it;
  const std::uint64_t range = std::uint64_t{*hi_it} - lo + 1;
  if (range > 64 * std::uint64_t{slots->size()} + 4096) {
    std::sort(slots->begin(), slots->end());
    slots->erase(std::unique(slots->begin(), slots->end()), slots->end());
    return;
  }
  std::vector<std::uint64_t> bits(static_cast<std::size_t>((range + 63) / 64), 0);
  for (Slot s : *slots) bits[(s - lo) >> 6] |= std::uint64_t{1} << ((s - lo) & 63);
  slots->clear();
  for (std::size_t w = 0; w < bits.size(); ++w) {
    for (std::uint64_t word = bits[w]; word != 0; word &= word - 1) {
      const std::size_t bit = static_cast<std::size_t>(std::countr_zero(word));
      slots->push_back(lo + static_cast<Slot>(w * 64 + bit));
    }
  }
}

}  // namespace scanclean::outliers_internal
