#include "server/tools/relax.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <optional>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/core/boundary.h"
#include "server/core/interpolate.h"
#include "server/core/kd_index.h"
#include "server/core/mix.h"
#include "server/core/parallel.h"
#include "server/core/spacing.h"
#include "server/core/splat_radii.h"
#include "server/tools/tool_definition.h"
#include "server/tools/tool_util.h"

namespace scanclean {
namespace {

// Particles per parallel block; cancellation is polled once per block.
constexpr std::size_t kBlock = 256;
// Neighbours of the splat-radius re-estimate (EstimateSplatRadii's default).
constexpr int kRadiusK = 8;
// The fixed neighbours are searched within this many repulsion radii.
constexpr float kFixedSearchRadii = 3.0f;
// Particles closer than this fraction of r count as coincident: eq. 1 gives no direction.
constexpr float kCoincidentFraction = 1e-6f;
// Bounds of the radius scale carried over from the old radii.
constexpr double kMinRadiusScale = 1e-3;
constexpr double kMaxRadiusScale = 1e3;

absl::Status Cancelled() { return absl::CancelledError("relax cancelled"); }

// A unit direction for the coincident pair (a, b), antisymmetric: PairDirection(a, b) ==
// -PairDirection(b, a), so the two particles move apart. Depends only on the ids.
Eigen::Vector3f PairDirection(PointId a, PointId b) {
  const PointId lo = std::min(a, b), hi = std::max(a, b);
  std::uint64_t h = SplitMix64((static_cast<std::uint64_t>(lo) << 32) | hi);
  Eigen::Vector3f u;
  for (int c = 0; c < 3; ++c) {
    h = SplitMix64(h);
    u[c] = static_cast<float>(static_cast<double>(h >> 11) * 0x1.0p-53 * 2.0 - 1.0);
  }
  const float norm = u.norm();
  u = norm > 1e-3f ? Eigen::Vector3f(u / norm) : Eigen::Vector3f::UnitX();
  return a == lo ? Eigen::Vector3f(-u) : u;
}

// Membership in a sorted slot list: a bitmap when the list is a large share of the set,
// else a binary search.
class SlotMembership {
 public:
  SlotMembership(const PointSet& points, std::span<const Slot> sorted) : sorted_(sorted) {
    if (sorted.size() * 8 >= points.slot_count()) {
      dense_.assign(points.slot_count(), false);
      for (Slot s : sorted) dense_[s] = true;
    }
  }
  bool Contains(Slot s) const {
    if (!dense_.empty()) return s < dense_.size() && dense_[s];
    return std::binary_search(sorted_.begin(), sorted_.end(), s);
  }

 private:
  std::span<const Slot> sorted_;
  std::vector<bool> dense_;
};

// The median of the positive, finite values of `values`, or `fallback`.
double MedianOr(std::vector<double> values, double fallback) {
  std::erase_if(values, [](double v) { return !(v > 0.0) || !std::isfinite(v); });
  if (values.empty()) return fallback;
  const auto mid = values.begin() + static_cast<std::ptrdiff_t>(values.size() / 2);
  std::nth_element(values.begin(), mid, values.end());
  return *mid;
}

// Splat radii of the relaxed points: EstimateSplatRadii over a copy of the vicinity with the
// moving points at `relaxed`, scaled by the median old-radius / estimate ratio on the original
// configuration. `moving_in_vicinity[i]` is the index of moving point i in `vicinity`.
absl::StatusOr<std::vector<float>> RelaxedRadii(const PointSet& points,
                                                std::span<const Slot> vicinity,
                                                std::span<const Slot> moving,
                                                std::span<const std::size_t> moving_in_vicinity,
                                                std::span<const Eigen::Vector3f> relaxed,
                                                int threads, const Interrupter* interrupter) {
  PointSet before, after;
  before.Reserve(vicinity.size());
  after.Reserve(vicinity.size());
  for (Slot s : vicinity) {
    before.Add(points.positions()[s]);
    after.Add(points.positions()[s]);
  }
  std::vector<Slot> local(moving.size());
  for (std::size_t i = 0; i < moving.size(); ++i) {
    local[i] = static_cast<Slot>(moving_in_vicinity[i]);
    after.mutable_positions()[local[i]] = relaxed[i];
  }
  SplatRadiusOptions estimate;
  estimate.k = kRadiusK;
  estimate.threads = threads;
  absl::StatusOr<std::vector<float>> old_estimate =
      EstimateSplatRadii(before, local, estimate, interrupter);
  if (!old_estimate.ok()) return old_estimate.status();
  std::vector<double> ratios(moving.size());
  for (std::size_t i = 0; i < moving.size(); ++i) {
    ratios[i] = static_cast<double>(points.radii()[moving[i]]) / (*old_estimate)[i];
  }
  const double scale =
      std::clamp(MedianOr(std::move(ratios), 1.0), kMinRadiusScale, kMaxRadiusScale);
  estimate.scale = static_cast<float>(scale);
  return EstimateSplatRadii(after, local, estimate, interrupter);
}

// How far past a boundary of the original sampling (FrontDepth: a hole's rim, an open
// border) a particle may go: kMaxUncovered times the local spacing of the nearest original
// (its distance to the kSpacingRank-th nearest other original), and at least kMaxUncovered r
// (the nearest original may sit in a clump). In the interior, where the originals surround a
// particle, it may go anywhere.
class Coverage {
 public:
  static constexpr int kSpacingRank = 6;
  // Originals around a particle for FrontDepth.
  static constexpr int kBoundaryK = 12;

  explicit Coverage(std::span<const Slot> vicinity)
      : vicinity_(vicinity), allowed_(vicinity.size(), 0.0f) {}
  // The local spacing of every original; false when cancelled.
  bool Measure(const PointSet& points, const MlsSurface& surface, double fraction, int threads,
               const Interrupter* interrupter) {
    return ParallelFor(
        vicinity_.size(), kBlock, threads, interrupter, [&](std::size_t b, std::size_t e) {
          std::vector<Neighbor> found;
          for (std::size_t j = b; j != e; ++j) {
            surface.index().Knn(points.positions()[vicinity_[j]], kSpacingRank + 1, &found);
            if (!found.empty()) {
              allowed_[j] = static_cast<float>(fraction) * std::sqrt(found.back().dist2);
            }
          }
        });
  }
  // How far past the boundary a particle whose nearest original is `slot` may be.
  float AllowedDepth(Slot slot) const {
    const auto it = std::lower_bound(vicinity_.begin(), vicinity_.end(), slot);
    if (it == vicinity_.end() || *it != slot) return 0.0f;
    return allowed_[static_cast<std::size_t>(it - vicinity_.begin())];
  }

 private:
  std::span<const Slot> vicinity_;
  std::vector<float> allowed_;
};

}  // namespace

const OptionList<RelaxOptions>& RelaxOptionList() {
  static const auto* const list = new OptionList<RelaxOptions>(
      OptionList<RelaxOptions>()
          .Int("iterations", &RelaxOptions::iterations,
               OptionRange::Closed(1, RelaxOptions::kMaxIterations),
               "Euler steps, each followed by an MLS projection")
          .Real("radius", &RelaxOptions::radius, OptionRange::AtLeast(0),
                "repulsion radius r; auto (or 0): radius_factor x the scope's spacing")
          .Unit("world units")
          .AutoAt(0)
          .Real("radius_factor", &RelaxOptions::radius_factor,
                OptionRange::OpenClosed(0, RelaxOptions::kMaxRadiusFactor),
                "r as a multiple of the scope's spacing")
          .Unit("spacings")
          .Real("radius_start", &RelaxOptions::radius_start,
                OptionRange::Closed(1, RelaxOptions::kMaxRadiusStart),
                "radius of the first iteration as a multiple of r, shrinking to r at the last")
          .Unit("multiples of r")
          .Real("step", &RelaxOptions::step, OptionRange::OpenClosed(0, RelaxOptions::kMaxStep),
                absl::StrCat("force constant x time step; one step moves a point by at most ",
                             FormatOptionNumber(RelaxOptions::kMaxMoveFraction), " r"))
          .Int("fixed_k", &RelaxOptions::fixed_k, OptionRange::Closed(1, RelaxOptions::kMaxFixedK),
               "n nearest neighbours searched for fixed points (paper 4.3)")
          .Unit("points")
          .Int("attribute_k", &RelaxOptions::attribute_k,
               OptionRange::Closed(1, RelaxOptions::kMaxAttributeK),
               "original points blended into attributes")
          .Unit("points")
          .Include(&RelaxOptions::mls, MlsOptionList(), "mls.",
                   {"degree", "shrink", "h", "h_scale", "k"})
          .Threads(&RelaxOptions::threads));
  return *list;
}

absl::Status Validate(const RelaxOptions& options) { return RelaxOptionList().Validate(options); }

const ToolDefinition& RelaxTool() {
  static const auto* const tool = new ToolDefinition(
      "relax",
      "evens out the point distribution by repulsion and MLS re-projection (paper 4.3, 5.5); "
      "non-selected neighbours repel but stay fixed",
      ScopePolicy::kAllByDefault, RelaxOptionList(),
      [](const ToolInput& in, const RelaxOptions& options) {
        return RelaxPoints(in.view, ResolveScope(in.view, in.scope), options, in.interrupter);
      });
  return *tool;
}

absl::StatusOr<Edit> RelaxPoints(const PointView& view, std::span<const Slot> scope_slots,
                                 const RelaxOptions& options, const Interrupter* interrupter,
                                 RelaxStats* stats) {
  if (WasCancelled(interrupter)) return Cancelled();
  if (auto status = Validate(options); !status.ok()) return status;
  RelaxStats local_stats;
  RelaxStats& st = stats != nullptr ? *stats : local_stats;
  st = RelaxStats{};
  const PointSet& points = view.points;
  const auto positions = points.positions();
  const std::vector<Slot> scope = LiveSortedSlots(points, scope_slots);
  std::vector<Slot> moving;
  moving.reserve(scope.size());
  for (Slot s : scope) {
    if (positions[s].allFinite()) moving.push_back(s);
  }
  st.skipped = scope.size() - moving.size();
  st.moved = moving.size();
  const std::size_t m = moving.size();
  if (m == 0) return Edit{};

  // Repulsion radius r: given, or radius_factor times the scope's spacing.
  const std::optional<double> spacing =
      EstimateSampleSpacing(view.points, view.grid, moving, options.threads, interrupter);
  if (!spacing.has_value()) return Cancelled();
  st.spacing = *spacing;
  const float r =
      static_cast<float>(options.radius > 0.0 ? options.radius : options.radius_factor * *spacing);
  st.radius = r;
  Edit edit;
  edit.changed = MakeBatchFor(points, m);
  if (!(r > 0.0f) || !std::isfinite(r)) {
    // Nothing to derive a radius from (every neighbour coincident, or none): unchanged.
    for (Slot s : moving) AppendPoint(points, s, &edit.changed);
    return edit;
  }

  // Fixed points (§4.3): the non-selected among the fixed_k nearest neighbours of each
  // selected point, from the session's hash grid.
  const SlotMembership in_scope(points, scope);
  const std::size_t per = static_cast<std::size_t>(options.fixed_k) + 1;
  std::vector<Slot> candidates(m * per, kNoSlot);
  if (!ParallelFor(m, kBlock, options.threads, interrupter, [&](std::size_t b, std::size_t e) {
        std::vector<Neighbor> found;
        for (std::size_t i = b; i != e; ++i) {
          view.grid.KnnSearch(points, positions[moving[i]], static_cast<int>(per),
                              kFixedSearchRadii * r, &found);
          std::size_t c = 0;
          for (const Neighbor& n : found) {
            if (!in_scope.Contains(n.slot) && positions[n.slot].allFinite()) {
              candidates[i * per + c++] = n.slot;
            }
          }
        }
      })) {
    return Cancelled();
  }
  std::erase(candidates, kNoSlot);
  std::sort(candidates.begin(), candidates.end());
  candidates.erase(std::unique(candidates.begin(), candidates.end()), candidates.end());
  const std::vector<Slot>& fixed = candidates;
  st.fixed = fixed.size();

  // The MLS surface of the original points around the scope (and its fixed ring).
  Eigen::AlignedBox3f box;
  for (Slot s : moving) box.extend(positions[s]);
  for (Slot s : fixed) box.extend(positions[s]);
  const float support_spacing = *spacing > 0.0 ? static_cast<float>(*spacing) : r;
  const float margin = MlsSupportMargin(options.mls, support_spacing) + r;
  const std::vector<Slot> vicinity = SlotsNear(points, view.grid, box, margin);
  absl::StatusOr<MlsSurface> surface =
      MlsSurface::Build(points, vicinity, options.mls, options.threads);
  if (!surface.ok()) return surface.status();
  if (WasCancelled(interrupter)) return Cancelled();

  Coverage coverage(vicinity);
  if (!coverage.Measure(points, *surface, RelaxOptions::kMaxUncovered, options.threads,
                        interrupter)) {
    return Cancelled();
  }

  // Particles: the moving ones first, then the fixed ones (which never change).
  const std::size_t total = m + fixed.size();
  std::vector<Eigen::Vector3f> pos(total);
  std::vector<PointId> ids(total);
  for (std::size_t i = 0; i < m; ++i) {
    pos[i] = positions[moving[i]];
    ids[i] = points.id(moving[i]);
  }
  for (std::size_t j = 0; j < fixed.size(); ++j) {
    pos[m + j] = positions[fixed[j]];
    ids[m + j] = points.id(fixed[j]);
  }
  // Per-particle normal: the orientation hint of the next projection and, at the end, the
  // normal written (the old normal until the MLS surface supplies one).
  std::vector<Eigen::Vector3f> normals(m, Eigen::Vector3f::Zero());
  if (points.has_normals()) {
    for (std::size_t i = 0; i < m; ++i) {
      const Eigen::Vector3f& n = points.normals()[moving[i]];
      if (n.allFinite()) normals[i] = n;
    }
  }
  bool have_hints = points.has_normals();

  // Whether a particle has been projected once: its first projection may move it as far as
  // its noise (that is the denoising of the re-projection); after it, its steps are tangential
  // and a long projection is a jump.
  std::vector<std::uint8_t> settled(m, 0);
  const float step = static_cast<float>(options.step);
  const float coincident = kCoincidentFraction * r;
  std::vector<Eigen::Vector3f> next(m);
  for (int iteration = 0; iteration < options.iterations; ++iteration) {
    if (WasCancelled(interrupter)) return Cancelled();
    // 1-2. Repulsion (eq. 1) from the previous positions, explicit Euler step.
    KdIndex tree;
    if (auto status = tree.Build(std::span<const Eigen::Vector3f>(pos)); !status.ok()) {
      return status;
    }
    // This iteration's radius: radius_start * r at the first, shrinking linearly to r.
    const float ri = options.iterations > 1
                         ? r * static_cast<float>(options.radius_start +
                                                  (1.0 - options.radius_start) * iteration /
                                                      (options.iterations - 1))
                         : r;
    const float max_move = static_cast<float>(RelaxOptions::kMaxMoveFraction) * ri;
    const float max_jump = static_cast<float>(RelaxOptions::kMaxProjectionJump) * r;
    const float max_jump2 = max_jump * max_jump;
    const float min_allowed = static_cast<float>(RelaxOptions::kMaxUncovered) * r;
    if (!ParallelFor(m, kBlock, options.threads, interrupter, [&](std::size_t b, std::size_t e) {
          std::vector<Neighbor> found;
          for (std::size_t i = b; i != e; ++i) {
            tree.Radius(pos[i], ri, &found);
            Eigen::Vector3f force = Eigen::Vector3f::Zero();
            for (const Neighbor& n : found) {
              if (n.slot == i) continue;
              const float d = std::sqrt(n.dist2);
              if (!(d < ri)) continue;
              const Eigen::Vector3f dir = d > coincident
                                              ? Eigen::Vector3f((pos[i] - pos[n.slot]) / d)
                                              : PairDirection(ids[i], ids[n.slot]);
              force += (ri - d) * dir;
            }
            Eigen::Vector3f move = step * force;
            if (have_hints) {
              // In the tangent plane (as Turk's particles move): the normal part of the push
              // only moves a particle off the surface for the projection to undo, and near a
              // crease or a second sheet it carries the particle onto the wrong side.
              const Eigen::Vector3f n = normals[i].normalized();
              move -= n * n.dot(move);
            }
            const float length = move.norm();
            if (length > max_move) move *= max_move / length;
            next[i] = pos[i] + move;
          }
        })) {
      return Cancelled();
    }
    // 3. Back onto the MLS surface of the original points.
    MlsStats iteration_stats;
    absl::StatusOr<std::vector<MlsProjection>> projected = ProjectAll(
        *surface, next,
        have_hints ? std::span<const Eigen::Vector3f>(normals) : std::span<const Eigen::Vector3f>(),
        options.threads, interrupter, &iteration_stats);
    if (!projected.ok()) return projected.status();
    // A step is refused, and the particle stays where it was, when its projection jumped
    // (the fit reached another sheet or across a sparse gap) or when it would take the
    // particle past a boundary of the original sampling (an open border or a hole's rim
    // pushed outwards) by more than its allowance (Coverage).
    std::atomic<std::size_t> refused_jumps{0}, refused_outside{0};
    if (!ParallelFor(m, kBlock, options.threads, interrupter, [&](std::size_t b, std::size_t e) {
          std::vector<Neighbor> nearest;
          std::vector<Eigen::Vector3f> around;
          std::vector<float> angles;
          std::size_t jumps = 0, outside = 0;
          for (std::size_t i = b; i != e; ++i) {
            const MlsProjection& p = (*projected)[i];
            const bool on_surface = p.outcome != MlsOutcome::kUnchanged;
            const Eigen::Vector3f& to = on_surface ? p.position : next[i];
            if (on_surface && settled[i] && !((to - next[i]).squaredNorm() <= max_jump2)) {
              ++jumps;
              continue;
            }
            const Eigen::Vector3f& normal = on_surface ? p.normal : normals[i];
            if (normal.squaredNorm() > 0.0f) {
              // The kBoundaryK nearest originals, or all within r where they are closer (a
              // clump must not pass for the whole neighbourhood).
              surface->index().Knn(to, Coverage::kBoundaryK, &nearest);
              const Slot closest = nearest.empty() ? kNoSlot : nearest.front().slot;
              if (nearest.size() == Coverage::kBoundaryK && nearest.back().dist2 < r * r) {
                surface->index().Radius(to, r, &nearest);
              }
              around.clear();
              for (const Neighbor& n : nearest) around.push_back(points.positions()[n.slot]);
              const float allowed = std::max(min_allowed, coverage.AllowedDepth(closest));
              if (closest != kNoSlot && FrontDepth(to, normal, around, &angles) > allowed) {
                ++outside;
                continue;
              }
            }
            pos[i] = to;
            if (on_surface) {
              normals[i] = p.normal;
              settled[i] = 1;
            }
          }
          refused_jumps += jumps;
          refused_outside += outside;
        })) {
      return Cancelled();
    }
    st.refused_jumps += refused_jumps;
    st.refused_outside += refused_outside;
    have_hints = true;
    st.mls = iteration_stats;
    if (iteration + 1 == options.iterations && surface->scale_report().from_data) {
      st.h_quantiles = ScaleQuantiles(*projected);
    }
    ReportProgress(interrupter, "relax", 0.9 * (iteration + 1) / options.iterations);
  }

  // Attributes from the attribute_k nearest original points (§5.5), normals from the surface.
  const std::size_t ak = static_cast<std::size_t>(options.attribute_k);
  std::vector<Neighbor> sources(m * ak);
  std::vector<std::uint8_t> source_count(m, 0);
  if (!ParallelFor(m, kBlock, options.threads, interrupter, [&](std::size_t b, std::size_t e) {
        std::vector<Neighbor> found;
        for (std::size_t i = b; i != e; ++i) {
          surface->index().Knn(pos[i], options.attribute_k, &found);
          std::copy(found.begin(), found.end(), sources.begin() + i * ak);
          source_count[i] = static_cast<std::uint8_t>(found.size());
        }
      })) {
    return Cancelled();
  }
  for (std::size_t i = 0; i < m; ++i) {
    const Eigen::Vector3f normal = normals[i].squaredNorm() > 0.0f ? normals[i]
                                   : points.has_normals()          ? points.normals()[moving[i]]
                                                                   : Eigen::Vector3f::Zero();
    AppendInterpolated(points, std::span<const Neighbor>(sources.data() + i * ak, source_count[i]),
                       pos[i], normal, &edit.changed);
    edit.changed.ids.back() = ids[i];
  }

  if (points.has_radii()) {
    std::vector<std::size_t> moving_in_vicinity(m);
    for (std::size_t i = 0; i < m; ++i) {
      const auto it = std::lower_bound(vicinity.begin(), vicinity.end(), moving[i]);
      if (it == vicinity.end() || *it != moving[i]) {
        return absl::InternalError("relax: a scope point is missing from its vicinity");
      }
      moving_in_vicinity[i] = static_cast<std::size_t>(it - vicinity.begin());
    }
    absl::StatusOr<std::vector<float>> radii =
        RelaxedRadii(points, vicinity, moving, moving_in_vicinity,
                     std::span<const Eigen::Vector3f>(pos.data(), m), options.threads, interrupter);
    if (!radii.ok()) return radii.status();
    edit.changed.radii = std::move(*radii);
  }
  if (WasCancelled(interrupter)) return Cancelled();
  edit.stats["moved"] = static_cast<double>(st.moved);
  edit.stats["fixed"] = static_cast<double>(st.fixed);
  edit.stats["skipped"] = static_cast<double>(st.skipped);
  edit.stats["radius"] = st.radius;
  edit.stats["spacing"] = st.spacing;
  edit.stats["projected"] = static_cast<double>(st.mls.projected);
  edit.stats["not_converged"] = static_cast<double>(st.mls.not_converged);
  edit.stats["plane_fallback"] = static_cast<double>(st.mls.plane_fallback);
  edit.stats["unchanged"] = static_cast<double>(st.mls.unchanged);
  edit.stats["refused_jumps"] = static_cast<double>(st.refused_jumps);
  edit.stats["refused_outside"] = static_cast<double>(st.refused_outside);
  st.scale = surface->scale_report();
  if (st.scale.from_data) AddScaleStats(st.scale, st.h_quantiles, &edit.stats);
  ReportProgress(interrupter, "relax", 1.0);
  return edit;
}

}  // namespace scanclean
