#include "server/tools/smoother.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <iterator>
#include <limits>
#include <optional>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/core/kd_index.h"
#include "server/core/parallel.h"
#include "server/tools/tool_definition.h"
#include "server/tools/tool_util.h"

namespace scanclean {
namespace {

// Probes for the support margin of an adaptive h.
constexpr std::size_t kMarginProbes = 256;
// The margin covers this multiple of the 90th percentile of the probes' adaptive h.
constexpr double kMarginSafety = 1.25;

// The smooth step 3t^2 - 2t^3 of t clamped to [0, 1]: 0 at the border, 1 at depth D, with zero
// slope at both ends.
double SmoothStep(double t) {
  t = std::clamp(t, 0.0, 1.0);
  return t * t * (3.0 - 2.0 * t);
}

// How far (local units) MLS support reaches beyond the scope: cutoff * h for a global h, else
// cutoff * h of the probed adaptive scales (90th percentile, with a safety factor).
float SupportMargin(const PointView& view, std::span<const Slot> slots, const MlsOptions& mls,
                    int threads) {
  if (mls.h > 0.0) return static_cast<float>(mls.cutoff * mls.h);
  const PointSet& points = view.points;
  const std::size_t stride = std::max<std::size_t>(1, slots.size() / kMarginProbes);
  const std::size_t probes = (slots.size() + stride - 1) / stride;
  const float cell = view.grid.cell_size();
  std::vector<double> probed(probes, std::numeric_limits<double>::quiet_NaN());  // NaN: none
  ParallelFor(probes, 16, threads, nullptr, [&](std::size_t begin, std::size_t end) {
    std::vector<Neighbor> neighbors;
    for (std::size_t j = begin; j < end; ++j) {
      const Eigen::Vector3f& p = points.positions()[slots[j * stride]];
      if (!p.allFinite()) continue;
      for (float reach : {cell, 4.0f * cell, 16.0f * cell}) {
        view.grid.KnnSearch(points, p, mls.k, reach, &neighbors);
        if (static_cast<int>(neighbors.size()) >= mls.k) break;
      }
      if (neighbors.empty()) continue;
      double sum = 0.0;
      for (const Neighbor& nb : neighbors) sum += std::sqrt(static_cast<double>(nb.dist2));
      // With the scale chosen from the data, the largest candidate.
      const double factor = mls.h_scale > 0.0 ? mls.h_scale : MlsLargestScaleFactor();
      probed[j] = factor * sum / static_cast<double>(neighbors.size());
    }
  });
  std::vector<double> hs;
  for (double h : probed) {
    if (!std::isnan(h)) hs.push_back(h);
  }
  if (hs.empty()) return cell;
  const std::size_t p90 = std::min(hs.size() - 1, hs.size() * 9 / 10);
  std::nth_element(hs.begin(), hs.begin() + p90, hs.end());
  return static_cast<float>(kMarginSafety * mls.cutoff * hs[p90]);
}

}  // namespace

const OptionList<SmoothOptions>& SmoothOptionList() {
  static const auto* const list = new OptionList<SmoothOptions>(
      OptionList<SmoothOptions>()
          .Real("alpha", &SmoothOptions::alpha,
                OptionRange::Closed(SmoothOptions::kMinAlpha, SmoothOptions::kMaxAlpha),
                "blend towards the MLS projection (paper eq. 7); < 0 enhances detail")
          .Include(&SmoothOptions::mls, MlsOptionList(), "mls.",
                   {"degree", "shrink", "h", "h_scale", "k", "cutoff"})
          .Real("border", &SmoothOptions::border, OptionRange::AtLeast(0),
                "attenuation distance D to the scope's border; 0 = off")
          .Unit("world units")
          .Threads(&SmoothOptions::threads));
  return *list;
}

absl::Status Validate(const SmoothOptions& options) { return SmoothOptionList().Validate(options); }

const ToolDefinition& SmoothTool() {
  static const auto* const tool = new ToolDefinition(
      "smooth",
      "MLS smoother: p = (1 - alpha) p + alpha p', p' the MLS projection (paper 5.4, eq. 7); "
      "alpha < 0 enhances detail",
      ScopePolicy::kAllByDefault, SmoothOptionList(),
      [](const ToolInput& in, const SmoothOptions& options) {
        return SmoothMls(in.view, ResolveScope(in.view, in.scope), options, in.interrupter);
      });
  return *tool;
}

absl::StatusOr<Edit> SmoothMls(const PointView& view, std::span<const Slot> scope_slots,
                               const SmoothOptions& options, const Interrupter* interrupter,
                               SmoothStats* stats) {
  if (WasCancelled(interrupter)) return absl::CancelledError("smooth cancelled");
  if (auto status = Validate(options); !status.ok()) return status;
  const PointSet& points = view.points;
  const std::vector<Slot> slots = LiveSortedSlots(points, scope_slots);
  SmoothStats result;
  auto finish = [&](Edit edit) -> Edit {
    edit.stats["projected"] = static_cast<double>(result.mls.projected);
    edit.stats["not_converged"] = static_cast<double>(result.mls.not_converged);
    edit.stats["plane_fallback"] = static_cast<double>(result.mls.plane_fallback);
    edit.stats["unchanged"] = static_cast<double>(result.mls.unchanged);
    edit.stats["moved"] = static_cast<double>(result.moved);
    edit.stats["attenuated"] = static_cast<double>(result.attenuated);
    if (result.scale.from_data) AddScaleStats(result.scale, result.h_quantiles, &edit.stats);
    if (stats != nullptr) *stats = result;
    return edit;
  };
  if (slots.empty()) return finish(Edit{});

  const auto positions = points.positions();
  Eigen::AlignedBox3f box;
  for (Slot slot : slots) {
    if (positions[slot].allFinite()) box.extend(positions[slot]);
  }
  if (box.isEmpty()) {  // only non-finite positions: nothing to project
    result.mls.unchanged = slots.size();
    return finish(Edit{});
  }

  // The MLS surface of the original points around the scope.
  // A scope of every live point is its own vicinity (the search would return it again).
  const bool whole = slots.size() == points.size();
  std::vector<Slot> vicinity;
  if (!whole) {
    const float margin = SupportMargin(view, slots, options.mls, options.threads);
    vicinity = SlotsNear(points, view.grid, box, margin);
  }
  absl::StatusOr<MlsSurface> surface = MlsSurface::Build(
      points, whole ? std::span<const Slot>(slots) : std::span<const Slot>(vicinity), options.mls,
      options.threads);
  if (!surface.ok()) return surface.status();
  if (WasCancelled(interrupter)) return absl::CancelledError("smooth cancelled");

  std::vector<Eigen::Vector3f> xs(slots.size());
  std::vector<Eigen::Vector3f> hints;
  for (std::size_t i = 0; i < slots.size(); ++i) xs[i] = positions[slots[i]];
  if (points.has_normals()) {
    hints.resize(slots.size());
    for (std::size_t i = 0; i < slots.size(); ++i) hints[i] = points.normals()[slots[i]];
  }
  absl::StatusOr<std::vector<MlsProjection>> projected =
      ProjectAll(*surface, xs, hints, options.threads, interrupter, &result.mls);
  if (!projected.ok()) return projected.status();
  result.scale = surface->scale_report();
  if (result.scale.from_data) result.h_quantiles = ScaleQuantiles(*projected);

  // Border attenuation: the distance of each scope point to the nearest live point outside
  // the scope, searched up to D among the points near the scope.
  std::vector<float> factor(slots.size(), 1.0f);
  if (options.border > 0.0) {
    const float d = static_cast<float>(options.border);
    const std::vector<Slot> near = SlotsNear(points, view.grid, box, d);
    std::vector<Slot> outside;
    std::set_difference(near.begin(), near.end(), slots.begin(), slots.end(),
                        std::back_inserter(outside));
    if (!outside.empty()) {
      KdIndex index;
      if (auto status = index.Build(points, outside); !status.ok()) return status;
      const bool ok =
          ParallelFor(slots.size(), 1024, options.threads, interrupter,
                      [&](std::size_t begin, std::size_t end) {
                        std::vector<Neighbor> nearest;
                        for (std::size_t i = begin; i < end; ++i) {
                          if (!xs[i].allFinite()) continue;
                          index.Knn(xs[i], 1, &nearest);
                          if (nearest.empty()) continue;
                          const double distance = std::sqrt(static_cast<double>(nearest[0].dist2));
                          if (distance < options.border) {
                            factor[i] = static_cast<float>(SmoothStep(distance / options.border));
                          }
                        }
                      });
      if (!ok) return absl::CancelledError("smooth cancelled");
      for (float f : factor) result.attenuated += f < 1.0f ? 1 : 0;
    }
  }

  // Paper eq. 7 for positions and normals, in parallel over blocks of the scope: first the
  // new values and how many points of each block change, then the changed points written in
  // scope order at their blocks' offsets.
  const bool with_normals = points.has_normals();
  constexpr std::size_t kEditBlock = 4096;
  const std::size_t blocks = (slots.size() + kEditBlock - 1) / kEditBlock;
  std::vector<Eigen::Vector3f> moved_to(slots.size()), normal_to(with_normals ? slots.size() : 0);
  std::vector<std::uint8_t> changes(slots.size(), 0);
  std::vector<std::size_t> first_of(blocks + 1, 0);  // per block: its changed points, then offsets
  ParallelFor(blocks, 1, options.threads, nullptr,
              [&](std::size_t begin_block, std::size_t end_block) {
                for (std::size_t b = begin_block; b < end_block; ++b) {
                  const std::size_t stop = std::min(slots.size(), (b + 1) * kEditBlock);
                  for (std::size_t i = b * kEditBlock; i < stop; ++i) {
                    const MlsProjection& proj = (*projected)[i];
                    if (proj.outcome == MlsOutcome::kUnchanged) continue;
                    const double a = options.alpha * static_cast<double>(factor[i]);
                    if (a == 0.0) continue;
                    const Slot slot = slots[i];
                    const Eigen::Vector3d p = xs[i].cast<double>();
                    const Eigen::Vector3f moved =
                        ((1.0 - a) * p + a * proj.position.cast<double>()).cast<float>();
                    if (!moved.allFinite()) continue;
                    Eigen::Vector3f normal = Eigen::Vector3f::Zero();
                    if (with_normals) {
                      const Eigen::Vector3f& n0 = points.normals()[slot];
                      normal = n0;
                      if (!n0.allFinite() || n0.squaredNorm() == 0.0f) {
                        if (a > 0.0) normal = proj.normal;
                      } else {
                        const Eigen::Vector3d blend =
                            (1.0 - a) * n0.cast<double>() + a * proj.normal.cast<double>();
                        const double length = blend.norm();
                        if (length > 1e-12 && std::isfinite(length))
                          normal = (blend / length).cast<float>();
                      }
                      normal_to[i] = normal;
                    }
                    if (moved == xs[i] && (!with_normals || normal == points.normals()[slot]))
                      continue;
                    moved_to[i] = moved;
                    changes[i] = 1;
                    ++first_of[b + 1];
                  }
                }
              });
  for (std::size_t b = 0; b < blocks; ++b) first_of[b + 1] += first_of[b];
  Edit edit;
  edit.changed = MakeBatchOfSize(points, first_of[blocks]);
  ParallelFor(blocks, 1, options.threads, nullptr,
              [&](std::size_t begin_block, std::size_t end_block) {
                for (std::size_t b = begin_block; b < end_block; ++b) {
                  const std::size_t stop = std::min(slots.size(), (b + 1) * kEditBlock);
                  std::size_t at = first_of[b];
                  for (std::size_t i = b * kEditBlock; i < stop; ++i) {
                    if (changes[i] == 0) continue;
                    CopyPoint(points, slots[i], at, &edit.changed);
                    edit.changed.positions[at] = moved_to[i];
                    if (with_normals) edit.changed.normals[at] = normal_to[i];
                    ++at;
                  }
                }
              });
  result.moved = first_of[blocks];
  if (WasCancelled(interrupter)) return absl::CancelledError("smooth cancelled");
  return finish(std::move(edit));
}

}  // namespace scanclean
