#include "server/tools/outliers/scales.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <optional>
#include <vector>

#include "server/core/kd_index.h"
#include "server/core/parallel.h"
#include "server/core/plane_fit.h"

namespace scanclean::outliers_internal {
namespace {

// Probes per parallel block; cancellation is polled once per block.
constexpr std::size_t kProbeBlock = 256;

// The squared distances from the point at `self` to its kProfileLength nearest other live
// points, ascending, into `dist2` (fewer when the set has fewer). Through the session grid
// (radius doubled from one cell until the list is full or the radius spans the set) or the
// tree; both sum the squared distances in float as the tree does, so the lists agree.
class ProfileSearch {
 public:
  ProfileSearch(const PointView& view, float extent) : view_(view), extent_(extent) {
    if (view.grid.size() != view.points.size()) {
      tree_.emplace();
      if (!tree_->Build(view.points).ok()) tree_.reset();
    }
  }

  void Profile(Slot self, std::vector<Neighbor>* found, std::vector<float>* dist2) const {
    const Eigen::Vector3f& p = view_.points.positions()[self];
    constexpr int kWanted = kProfileLength + 1;  // the point itself is among them
    found->clear();
    if (tree_.has_value()) {
      tree_->Knn(p, kWanted, found);
    } else if (view_.grid.size() == view_.points.size()) {
      for (float r = view_.grid.cell_size();; r *= 2.0f) {
        view_.grid.KnnSearch(view_.points, p, kWanted, r, found);
        if (static_cast<int>(found->size()) >= kWanted || !(r < extent_)) break;
      }
    }
    dist2->clear();
    bool dropped_self = false;
    for (const Neighbor& nb : *found) {
      if (!dropped_self && nb.slot == self) {
        dropped_self = true;
        continue;
      }
      if (static_cast<int>(dist2->size()) < kProfileLength) dist2->push_back(nb.dist2);
    }
  }

 private:
  const PointView& view_;
  const float extent_;
  std::optional<KdIndex> tree_;
};

}  // namespace

float PatchRoughness(std::span<const Eigen::Vector3f> positions, std::span<const Neighbor> found,
                     std::vector<Eigen::Vector3d>* patch) {
  patch->clear();
  for (const Neighbor& nb : found) {
    if (static_cast<int>(patch->size()) > kPatchNeighbours) break;
    patch->push_back(positions[nb.slot].cast<double>());
  }
  if (static_cast<int>(patch->size()) <= kPatchNeighbours) {
    return std::numeric_limits<float>::quiet_NaN();
  }
  const PlaneFit fit = FitPlane(*patch);
  if (fit.dimension < 2) return std::numeric_limits<float>::quiet_NaN();
  return static_cast<float>(std::sqrt(std::max(0.0, fit.eigenvalues[0])));
}

int KFromRoughness(double roughness) { return roughness >= kRoughPatch ? kRoughK : kQuietK; }

int TightGroupMates(std::span<const float> dist2) {
  if (static_cast<int>(dist2.size()) < kProfileLength) return 0;
  const double last = dist2[kProfileLength - 1];
  if (!(last > 0.0) || !std::isfinite(last)) return 0;
  int mates = 0;
  for (int j = 1; j < kProfileLength; ++j) {
    const double expected = kGroupDensity * static_cast<double>(j) / kProfileLength * last;
    if (static_cast<double>(dist2[j - 1]) < expected) mates = j;
  }
  return mates;
}

int SkipFromMates(std::span<const int> mates, int* quantile) {
  std::vector<int> counted;
  for (int m : mates) {
    if (m >= kMinMates) counted.push_back(m);
  }
  int q = 0;
  if (!counted.empty()) {
    // Nearest rank: the smallest value with at least kGroupQuantile of the groups at or below.
    const std::size_t rank =
        static_cast<std::size_t>(std::ceil(kGroupQuantile * static_cast<double>(counted.size())));
    const std::size_t index = std::min(counted.size(), std::max<std::size_t>(rank, 1)) - 1;
    std::nth_element(counted.begin(), counted.begin() + static_cast<std::ptrdiff_t>(index),
                     counted.end());
    q = counted[index];
  }
  if (quantile != nullptr) *quantile = q;
  const int skip = static_cast<int>(std::ceil(kSkipMargin * static_cast<double>(q)));
  return std::clamp(skip, kMinAutoSkip, kMaxAutoSkip);
}

absl::StatusOr<OutlierScales> ChooseScales(const PointView& view, std::span<const Slot> scope,
                                           const OutlierOptions& options,
                                           const Interrupter* interrupter) {
  OutlierScales scales;
  scales.k = options.k.value_or(kQuietK);
  scales.skip = options.skip.value_or(0);
  if (options.k.has_value() && options.skip.has_value()) return scales;
  scales.skip_from_data = !options.skip.has_value();
  scales.k_from_data = !options.k.has_value();
  const PointSet& points = view.points;
  const auto positions = points.positions();
  std::vector<Slot> probes;
  const std::size_t target = std::max(kMinProbes, scope.size() / kProbeDivisor);
  const std::size_t stride = std::max<std::size_t>(1, scope.size() / target);
  for (std::size_t i = 0; i < scope.size(); i += stride) {
    if (positions[scope[i]].allFinite()) probes.push_back(scope[i]);
  }
  Eigen::AlignedBox3f box;
  for (Slot s = 0; s < points.slot_count(); ++s) {
    if (points.is_live(s) && positions[s].allFinite()) box.extend(positions[s]);
  }
  const float extent = box.isEmpty() ? 0.0f : 2.0f * box.sizes().norm();
  const ProfileSearch search(view, extent);
  std::vector<int> groups(probes.size(), 0);
  std::vector<float> nearest(probes.size(), std::numeric_limits<float>::quiet_NaN());
  std::vector<float> farthest(probes.size(), 0.0f);
  std::vector<float> roughness(probes.size(), std::numeric_limits<float>::quiet_NaN());
  std::atomic<bool> cancelled{false};
  tbb::task_arena arena(ResolveThreads(options.threads));
  arena.execute([&] {
    tbb::parallel_for(tbb::blocked_range<std::size_t>(0, probes.size(), kProbeBlock),
                      [&](const tbb::blocked_range<std::size_t>& range) {
                        if (cancelled.load(std::memory_order_relaxed)) return;
                        if (WasCancelled(interrupter)) {
                          cancelled.store(true, std::memory_order_relaxed);
                          return;
                        }
                        std::vector<Neighbor> found;
                        std::vector<float> dist2;
                        std::vector<Eigen::Vector3d> patch;
                        for (std::size_t i = range.begin(); i != range.end(); ++i) {
                          search.Profile(probes[i], &found, &dist2);
                          groups[i] = TightGroupMates(dist2);
                          roughness[i] = PatchRoughness(positions, found, &patch);
                          if (!dist2.empty()) nearest[i] = std::sqrt(dist2.front());
                          farthest[i] = static_cast<int>(dist2.size()) < kProfileLength
                                            ? std::numeric_limits<float>::infinity()
                                            : std::sqrt(dist2.back());
                        }
                      });
  });
  if (cancelled.load() || WasCancelled(interrupter)) {
    return absl::CancelledError("outlier classification cancelled");
  }
  if (scales.skip_from_data) scales.skip = SkipFromMates(groups, &scales.group_mates);
  scales.probes = probes.size();
  for (float r : farthest) scales.profile_reach = std::max(scales.profile_reach, r);
  std::vector<float> spacing;
  for (float d : nearest) {
    if (std::isfinite(d)) spacing.push_back(d);
  }
  if (!spacing.empty()) {
    const auto mid = spacing.begin() + static_cast<std::ptrdiff_t>(spacing.size() / 2);
    std::nth_element(spacing.begin(), mid, spacing.end());
    scales.spacing = *mid;
  }
  std::vector<float> rough;
  for (float r : roughness) {
    if (std::isfinite(r)) rough.push_back(r);
  }
  if (!rough.empty() && scales.spacing > 0.0) {
    const auto mid = rough.begin() + static_cast<std::ptrdiff_t>(rough.size() / 2);
    std::nth_element(rough.begin(), mid, rough.end());
    scales.roughness = *mid / scales.spacing;
  }
  if (scales.k_from_data) scales.k = KFromRoughness(scales.roughness);
  return scales;
}

}  // namespace scanclean::outliers_internal
