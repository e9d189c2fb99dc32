#include "server/core/splat_radii.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "server/core/kd_index.h"
#include "server/core/knn_graph.h"

namespace scanclean {
namespace {

constexpr int kMaxK = 1024;
// How many extra neighbours (copies of positions) a query looks past before
// giving up.
constexpr int kMaxDuplicates = 1024;

// Mean distance from `p` to its k nearest distinct positions other than p
// itself, or a negative value when there is none. Copies of a position count
// once.
float MeanSpacing(const KdIndex& index, const PointSet& set, const Eigen::Vector3f& p, int k,
                  std::vector<Neighbor>* found, std::vector<Neighbor>* distinct) {
  const auto positions = set.positions();
  int wanted = k + 1;
  while (true) {
    index.Knn(p, wanted, found);
    distinct->clear();
    for (const Neighbor& n : *found) {
      if (!(n.dist2 > 0.0f)) continue;
      // Copies have equal distances, so only the tail run with the same dist2
      // can hold one.
      bool copy = false;
      for (auto it = distinct->rbegin(); it != distinct->rend() && it->dist2 == n.dist2; ++it) {
        if (positions[it->slot] == positions[n.slot]) {
          copy = true;
          break;
        }
      }
      if (!copy) distinct->push_back(n);
      if (distinct->size() == static_cast<std::size_t>(k)) break;
    }
    const bool exhausted = found->size() < static_cast<std::size_t>(wanted);
    if (distinct->size() == static_cast<std::size_t>(k) || exhausted ||
        wanted >= k + 1 + kMaxDuplicates) {
      if (distinct->empty()) return -1.0f;
      double sum = 0.0;
      for (const Neighbor& n : *distinct) sum += std::sqrt(static_cast<double>(n.dist2));
      return static_cast<float>(sum / static_cast<double>(distinct->size()));
    }
    wanted = std::min(k + 1 + kMaxDuplicates, 2 * wanted + 8);
  }
}

}  // namespace

absl::Status Validate(const SplatRadiusOptions& options) {
  if (options.k < 1 || options.k > kMaxK) {
    return absl::InvalidArgumentError(
        absl::StrCat("k must be in [1, ", kMaxK, "], got ", options.k));
  }
  if (!(options.scale > 0.0f) || !std::isfinite(options.scale)) {
    return absl::InvalidArgumentError(
        absl::StrCat("scale must be > 0 and finite, got ", options.scale));
  }
  if (options.threads < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("threads must be >= 0 (0 = all cores), got ", options.threads));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<float>> EstimateSplatRadii(const PointSet& set,
                                                      std::span<const Slot> slots,
                                                      const SplatRadiusOptions& options,
                                                      const Interrupter* interrupter) {
  if (absl::Status status = Validate(options); !status.ok()) return status;
  for (Slot s : slots) {
    if (s >= set.slot_count() || !set.is_live(s)) {
      return absl::InvalidArgumentError(absl::StrCat("slot ", s, " is not a live slot"));
    }
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("splat radii cancelled");
  std::vector<float> radii(slots.size(), -1.0f);
  if (slots.empty()) return radii;

  KdIndex index;
  if (absl::Status status = index.Build(set); !status.ok()) return status;
  const auto positions = set.positions();
  const bool finished = ParallelFor(
      slots.size(), 1024, options.threads, interrupter, [&](std::size_t b, std::size_t e) {
        std::vector<Neighbor> found, distinct;
        for (std::size_t r = b; r != e; ++r) {
          const Eigen::Vector3f& p = positions[slots[r]];
          if (!p.allFinite()) continue;
          const float mean = MeanSpacing(index, set, p, options.k, &found, &distinct);
          if (mean > 0.0f) radii[r] = options.scale * mean;
        }
      });
  if (!finished) {
    return absl::CancelledError("splat radii cancelled");
  }

  // Points without spacing information take the median of the others (or 0).
  std::vector<float> defined;
  defined.reserve(radii.size());
  for (float r : radii) {
    if (r > 0.0f && std::isfinite(r)) defined.push_back(r);
  }
  float fallback = 0.0f;
  if (!defined.empty()) {
    auto mid = defined.begin() + defined.size() / 2;
    std::nth_element(defined.begin(), mid, defined.end());
    fallback = *mid;
  }
  for (float& r : radii) {
    if (!(r > 0.0f) || !std::isfinite(r)) r = fallback;
  }
  return radii;
}

}  // namespace scanclean
