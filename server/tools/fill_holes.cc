#include "server/tools/fill_holes.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <numeric>
#include <optional>
#include <tuple>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/core/brush.h"
#include "server/core/hash_grid.h"
#include "server/core/interpolate.h"
#include "server/core/kd_index.h"
#include "server/core/normals.h"
#include "server/core/parallel.h"
#include "server/core/spacing.h"
#include "server/core/splat_radii.h"
#include "server/core/status_util.h"
#include "server/tools/tool_definition.h"
#include "server/tools/tool_util.h"
#include "server/volume/hole_detection.h"
#include "server/volume/narrow_band.h"
#include "server/volume/zero_set.h"

namespace scanclean {
namespace {

constexpr char kStage[] = "fill-holes";
// Detection voxels, in spacings: every voxel over a sampled surface holds samples.
constexpr double kDetectionVoxels = 2.0;
// Points whose spacing estimate gives s (spread evenly over the scope).
constexpr std::size_t kSpacingProbes = 4096;
// A hole's ball of voxels reaches this many voxels beyond its rim, besides the band.
constexpr double kBallMarginVoxels = 3.0;
// Particle relaxation: repulsion radius in spacings (the relax tool's default factor) and step.
constexpr float kRelaxRadius = 1.5f;
constexpr float kRelaxStep = 0.2f;
// The hole region reaches this many voxels beyond the band (see ExtractGroup).
constexpr double kRegionSlackVoxels = 0.5;
// Seeds closer than this many spacings to a seed kept before them are dropped.
constexpr double kSeedSpacing = 0.8;
// Neighbours of the splat-radius estimate of new points (EstimateSplatRadii's default).
constexpr int kRadiusK = 8;
// Original points sampled for the ratio of their radii to their spacing.
constexpr std::size_t kRadiusProbes = 64;
// A hole counts for a selection scope when this share of its rim lies at selected points.
constexpr double kSelectedRimShare = 0.5;
// Rough bytes per sample of an MLS surface (copies, cell grid, k-d tree) and of a local copy
// with estimated normals.
constexpr std::size_t kSurfaceBytesPerSample = 160;

absl::Status Cancelled() { return absl::CancelledError("fill-holes cancelled"); }

// One ball of voxels around a hole (local frame).
struct Ball {
  Eigen::Vector3f center;
  float radius;
};

// Holes whose balls overlap, solved in one volume.
struct Group {
  std::vector<std::size_t> holes;  // indices into Plan::holes
  std::vector<Ball> balls;
  Eigen::AlignedBox3f box;
};

// Steps 1-2: spacing, rims, the holes to fill and their volumes.
struct Plan {
  double spacing = 0.0;
  float voxel = 0.0f;
  std::vector<DetectedRim> holes;
  std::vector<Group> groups;
  std::optional<BrushVolume> brush;  // the region constraint of a brush scope
};

// A group's volume after steps 3-4, with what extraction needs.
struct GroupVolume {
  DistanceVolume volume{1.0f};
  MlsSurface surface;
  std::vector<Slot> vicinity;  // set slots of the surface's samples, ascending
  bool local = false;          // the surface is over a copy of the vicinity (estimated normals)
  // The set slot of a surface sample (Neighbor::slot of surface.index()).
  Slot SetSlot(Slot s) const { return local ? vicinity[s] : s; }
};

std::size_t MiB(std::size_t bytes) { return (bytes + (std::size_t{1} << 20) - 1) >> 20; }

absl::Status CheckMemory(std::size_t need, const FillHolesOptions& options, std::string_view what,
                         FillHolesReport* report) {
  report->memory_bytes = std::max(report->memory_bytes, need);
  if (need <= static_cast<std::size_t>(options.memory_mib) * (std::size_t{1} << 20))
    return absl::OkStatus();
  return absl::ResourceExhaustedError(
      absl::StrCat("fill-holes: ", AbslView(what), " needs about ", MiB(need),
                   " MiB, over the bound of ", options.memory_mib,
                   " MiB (memory_mib); raise voxel or voxel_scale, lower max_size, or "
                   "confine the request to a brush"));
}

// Up to kSpacingProbes slots spread evenly over `slots`.
std::vector<Slot> Probes(std::span<const Slot> slots) {
  if (slots.size() <= kSpacingProbes) return {slots.begin(), slots.end()};
  std::vector<Slot> out;
  out.reserve(kSpacingProbes);
  for (std::size_t i = 0; i < kSpacingProbes; ++i) {
    out.push_back(slots[i * slots.size() / kSpacingProbes]);
  }
  return out;
}

Eigen::AlignedBox3f BoundsOf(const PointSet& points, std::span<const Slot> slots) {
  Eigen::AlignedBox3f box;
  for (Slot s : slots) box.extend(points.positions()[s]);
  return box;
}

// The rim share at selected points: the nearest region sample of every rim point.
double SelectedShare(const DetectedRim& rim, const KdIndex& region_index, const PointSet& points,
                     const Selection& selection) {
  if (rim.points.empty()) return 0.0;
  std::vector<Neighbor> nn;
  std::size_t selected = 0;
  for (const Eigen::Vector3f& p : rim.points) {
    region_index.Knn(p, 1, &nn);
    if (!nn.empty() && selection.Contains(points.id(nn[0].slot))) ++selected;
  }
  return static_cast<double>(selected) / static_cast<double>(rim.points.size());
}

absl::StatusOr<Plan> MakePlan(const PointView& view, const ToolScope& scope,
                              const FillHolesOptions& options, const Interrupter* interrupter,
                              FillHolesReport* report) {
  Plan plan;
  const PointSet& points = view.points;
  const auto positions = points.positions();
  std::vector<Slot> scope_slots = LiveSortedSlots(points, ResolveScope(view, scope));
  std::erase_if(scope_slots, [&](Slot s) { return !positions[s].allFinite(); });
  if (scope.kind == ToolScope::Kind::kBrush) plan.brush.emplace(scope.brush, points.origin());
  // The spacing comes from the scope, or for a brush over a hole without points from around it.
  std::vector<Slot> spacing_slots = scope_slots;
  if (spacing_slots.empty() && plan.brush.has_value()) {
    spacing_slots = SlotsNear(points, view.grid, plan.brush->local_bounds(), view.grid.cell_size());
    std::erase_if(spacing_slots, [&](Slot s) { return !positions[s].allFinite(); });
  }
  if (spacing_slots.empty()) return plan;
  const std::optional<double> spacing =
      EstimateSampleSpacing(points, view.grid, Probes(spacing_slots), options.threads, interrupter);
  if (!spacing.has_value()) return Cancelled();
  if (!(*spacing > 0.0) || !std::isfinite(*spacing)) return plan;
  plan.spacing = *spacing;
  plan.voxel =
      static_cast<float>(options.voxel > 0.0 ? options.voxel : options.voxel_scale * plan.spacing);
  report->spacing = plan.spacing;
  report->voxel = plan.voxel;

  // The samples the rims are found among: everything, or the region grown by the largest hole.
  const float reach =
      static_cast<float>(0.5 * options.max_size * plan.spacing + 4.0 * plan.spacing);
  std::vector<Slot> region;
  if (scope.kind == ToolScope::Kind::kAll) {
    region = std::move(scope_slots);
  } else {
    const Eigen::AlignedBox3f box =
        plan.brush.has_value() ? plan.brush->local_bounds() : BoundsOf(points, scope_slots);
    if (box.isEmpty()) return plan;
    region = SlotsNear(points, view.grid, box, reach);
    std::erase_if(region, [&](Slot s) { return !positions[s].allFinite(); });
  }
  if (region.empty()) return plan;
  if (absl::Status s = CheckMemory(
          EstimateRimDetectionBytes(region.size()) + region.size() * 2 * sizeof(Eigen::Vector3f),
          options, "rim detection", report);
      !s.ok()) {
    return s;
  }
  std::vector<Eigen::Vector3f> region_positions(region.size());
  std::vector<Eigen::Vector3f> region_normals;
  for (std::size_t i = 0; i < region.size(); ++i) region_positions[i] = positions[region[i]];
  if (points.has_normals()) {
    region_normals.resize(region.size());
    for (std::size_t i = 0; i < region.size(); ++i) region_normals[i] = points.normals()[region[i]];
  }
  if (WasCancelled(interrupter)) return Cancelled();
  HoleDetectionOptions detect;
  detect.voxel = static_cast<float>(kDetectionVoxels * plan.spacing);
  detect.threads = options.threads;
  absl::StatusOr<std::vector<DetectedRim>> rims =
      DetectRims(region_positions, region_normals, detect, interrupter);
  if (!rims.ok()) return rims.status();
  report->rims = rims->size();
  ReportProgress(interrupter, kStage, 0.15);

  // The holes to fill.
  KdIndex region_index;
  if (scope.kind == ToolScope::Kind::kSelection) {
    if (absl::Status s = region_index.Build(points, region); !s.ok()) return s;
  }
  const double max_diameter = options.max_size * plan.spacing;
  for (DetectedRim& rim : *rims) {
    if (!rim.hole) continue;
    ++report->holes;
    if (2.0 * rim.radius > max_diameter) {
      ++report->too_large;
      continue;
    }
    bool in_region = true;
    if (plan.brush.has_value()) {
      in_region = plan.brush->Contains(rim.center);
      for (const Eigen::Vector3f& p : rim.points) in_region = in_region || plan.brush->Contains(p);
    } else if (scope.kind == ToolScope::Kind::kSelection) {
      in_region = SelectedShare(rim, region_index, points, view.selection) >= kSelectedRimShare;
    }
    if (!in_region) {
      ++report->outside;
      continue;
    }
    plan.holes.push_back(std::move(rim));
  }
  report->filled = plan.holes.size();

  // Balls, merged into groups where they overlap (union-find, lowest index as root).
  const float margin = static_cast<float>((options.band + kBallMarginVoxels) * plan.voxel);
  std::vector<Ball> balls;
  for (const DetectedRim& h : plan.holes) balls.push_back({h.center, h.radius + margin});
  std::vector<std::size_t> parent(balls.size());
  std::iota(parent.begin(), parent.end(), 0);
  auto root = [&](std::size_t i) {
    while (parent[i] != i) i = parent[i] = parent[parent[i]];
    return i;
  };
  for (std::size_t i = 0; i < balls.size(); ++i) {
    for (std::size_t j = i + 1; j < balls.size(); ++j) {
      if ((balls[i].center - balls[j].center).norm() < balls[i].radius + balls[j].radius) {
        const std::size_t a = root(i), b = root(j);
        if (a != b) parent[std::max(a, b)] = std::min(a, b);
      }
    }
  }
  std::vector<std::int64_t> group_of(balls.size(), -1);
  for (std::size_t i = 0; i < balls.size(); ++i) {
    const std::size_t r = root(i);
    if (group_of[r] < 0) {
      group_of[r] = static_cast<std::int64_t>(plan.groups.size());
      plan.groups.emplace_back();
    }
    Group& g = plan.groups[group_of[r]];
    g.holes.push_back(i);
    g.balls.push_back(balls[i]);
    g.box.extend(balls[i].center - Eigen::Vector3f::Constant(balls[i].radius));
    g.box.extend(balls[i].center + Eigen::Vector3f::Constant(balls[i].radius));
  }
  report->groups = plan.groups.size();
  return plan;
}

// Voxels of a group's balls, counted without allocating (an upper bound for overlaps).
std::size_t BallVoxels(const Group& group, float voxel) {
  double sum = 0.0;
  for (const Ball& b : group.balls) {
    const double r = b.radius / voxel + 1.0;
    sum += 4.0 / 3.0 * std::numbers::pi * r * r * r;
  }
  return static_cast<std::size_t>(sum);
}

// Steps 3-4 for one group: vicinity, MLS surface (normals estimated where the set has none),
// the volume, its narrow band and the diffusion.
absl::StatusOr<GroupVolume> BuildGroupVolume(const PointView& view, const Group& group,
                                             const Plan& plan, const FillHolesOptions& options,
                                             const Interrupter* interrupter,
                                             FillHolesReport* report, VolumeSlice* band_slice,
                                             int slice_axis, int slice_index) {
  const PointSet& points = view.points;
  const auto positions = points.positions();
  GroupVolume out;
  out.vicinity = SlotsNear(points, view.grid, group.box,
                           MlsSupportMargin(options.mls, static_cast<float>(plan.spacing)));
  std::erase_if(out.vicinity, [&](Slot s) { return !positions[s].allFinite(); });
  const std::size_t need = DistanceVolume::EstimateBytes(BallVoxels(group, plan.voxel)) +
                           out.vicinity.size() * kSurfaceBytesPerSample;
  if (absl::Status s = CheckMemory(need, options, "the distance volume", report); !s.ok()) {
    return s;
  }
  if (points.has_normals()) {
    absl::StatusOr<MlsSurface> surface =
        MlsSurface::Build(points, out.vicinity, options.mls, options.threads);
    if (!surface.ok()) return surface.status();
    out.surface = *std::move(surface);
  } else {
    // The sign of the distance needs oriented normals: estimated over the vicinity (PCA and
    // propagation, server/core/normals.h), consistent within it.
    PointSet local;
    local.Reserve(out.vicinity.size());
    for (Slot s : out.vicinity) local.Add(positions[s]);
    std::vector<Slot> all(out.vicinity.size());
    std::iota(all.begin(), all.end(), Slot{0});
    NormalOptions normal_options;
    normal_options.k = options.normal_k;
    normal_options.threads = options.threads;
    absl::StatusOr<std::vector<Eigen::Vector3f>> normals =
        EstimateNormals(local, all, normal_options, interrupter);
    if (!normals.ok()) return normals.status();
    local.EnableNormals();
    for (std::size_t i = 0; i < all.size(); ++i) local.mutable_normals()[i] = (*normals)[i];
    report->normals_estimated += all.size();
    absl::StatusOr<MlsSurface> surface =
        MlsSurface::Build(local, all, options.mls, options.threads);
    if (!surface.ok()) return surface.status();
    out.surface = *std::move(surface);
    out.local = true;
  }
  if (WasCancelled(interrupter)) return Cancelled();
  out.volume = DistanceVolume(plan.voxel);
  for (const Ball& b : group.balls) {
    if (absl::Status s = out.volume.AddBall(b.center, b.radius); !s.ok()) return s;
  }
  if (absl::Status s = out.volume.Finalize(); !s.ok()) return s;
  report->voxels += out.volume.size();
  NarrowBandOptions band;
  band.observed_radius = static_cast<float>(options.band * plan.voxel);
  band.threads = options.threads;
  absl::StatusOr<NarrowBandReport> banded =
      ComputeNarrowBand(out.surface, band, interrupter, &out.volume);
  if (!banded.ok()) return banded.status();
  report->known += banded->known;
  report->mls.Merge(banded->mls);
  if (band_slice != nullptr) *band_slice = out.volume.Slice(slice_axis, slice_index);
  absl::StatusOr<DiffusionReport> diffused =
      out.volume.Diffuse(options.diffusion, options.threads, interrupter);
  if (!diffused.ok()) return diffused.status();
  report->unknown += diffused->unknown;
  report->iterations += diffused->iterations;
  report->converged = report->converged && diffused->converged;
  return out;
}

// The voxels where the zero set runs through a hole: unknown voxels with a face neighbour of
// the other sign, grown by `reach` voxels (Euclidean) within the domain.
std::vector<std::uint8_t> HoleRegion(const DistanceVolume& volume, double reach) {
  const int r = static_cast<int>(std::floor(reach));
  const double r2 = reach * reach;
  const std::size_t n = volume.size();
  const auto values = volume.values();
  const auto states = volume.states();
  std::vector<std::uint8_t> region(n, 0);
  for (std::size_t i = 0; i < n; ++i) {
    if (states[i] != VoxelState::kUnknown) continue;
    bool crossing = false;
    for (std::int64_t j : volume.Neighbours(i)) {
      if (j >= 0 && (values[i] < 0.0f) != (values[j] < 0.0f)) crossing = true;
    }
    if (!crossing) continue;
    const VoxelCoord c = volume.coord(i);
    for (int dx = -r; dx <= r; ++dx) {
      for (int dy = -r; dy <= r; ++dy) {
        for (int dz = -r; dz <= r; ++dz) {
          if (dx * dx + dy * dy + dz * dz > r2) continue;
          const std::int64_t j = volume.Find(c + VoxelCoord(dx, dy, dz));
          if (j >= 0) region[j] = 1;
        }
      }
    }
  }
  return region;
}

// Drops the points of `xs` (in order) within `spacing` of a point kept before them (a hash grid
// of the kept points, cell edge `spacing`).
std::vector<Eigen::Vector3f> Thin(const std::vector<Eigen::Vector3f>& xs, float spacing) {
  PointSet kept;
  HashGrid grid(spacing);
  std::vector<Neighbor> near;
  for (const Eigen::Vector3f& x : xs) {
    grid.RadiusSearch(kept, x, spacing, &near);
    if (std::any_of(near.begin(), near.end(), [&](const Neighbor& n) {
          return (kept.positions()[n.slot] - x).squaredNorm() < spacing * spacing;
        })) {
      continue;
    }
    grid.Insert(kept.Add(x), x);
  }
  return {kept.positions().begin(), kept.positions().end()};
}

// Step 5 for one group: new points in the group's holes, appended to `edit.added`.
absl::Status ExtractGroup(const PointView& view, const Plan& plan, const GroupVolume& g,
                          const FillHolesOptions& options, const Interrupter* interrupter,
                          FillHolesReport* report, Edit* edit) {
  const PointSet& points = view.points;
  const DistanceVolume& volume = g.volume;
  const float s = static_cast<float>(plan.spacing);
  // The unknown voxels lie band * voxel or more from every sample: the region reaches back to
  // the rim, and half a voxel beyond for the voxels the zero set crosses.
  const std::vector<std::uint8_t> region = HoleRegion(volume, options.band + kRegionSlackVoxels);
  auto in_region = [&](const Eigen::Vector3f& x) {
    const std::int64_t i = volume.Find(volume.CoordOf(x));
    return i >= 0 && region[i] != 0 && (!plan.brush.has_value() || plan.brush->Contains(x));
  };
  const KdIndex& index = g.surface.index();
  const float gap2 = static_cast<float>(options.gap * options.gap) * s * s;
  auto missing = [&](const Eigen::Vector3f& x) {
    std::vector<Neighbor> nn;
    index.Knn(x, 1, &nn);
    return nn.empty() || nn[0].dist2 >= gap2;
  };
  // Seeds: the mesher's vertices in the holes where points are missing, thinned.
  absl::StatusOr<ZeroSetMesh> mesh =
      volume.ExtractZeroSet(static_cast<float>((options.band + 1.0) * plan.voxel));
  if (!mesh.ok()) return mesh.status();
  std::vector<Eigen::Vector3f> seeds;
  for (const Eigen::Vector3f& x : mesh->vertices) {
    if (in_region(x) && missing(x)) seeds.push_back(x);
  }
  report->candidates += seeds.size();
  // Mesher vertices come in the mesher's (deterministic) order; sort by position so that the
  // thinning does not depend on it.
  std::sort(seeds.begin(), seeds.end(), [](const Eigen::Vector3f& a, const Eigen::Vector3f& b) {
    return std::tie(a.x(), a.y(), a.z()) < std::tie(b.x(), b.y(), b.z());
  });
  std::vector<Eigen::Vector3f> fresh = Thin(seeds, static_cast<float>(kSeedSpacing) * s);
  if (WasCancelled(interrupter)) return Cancelled();
  if (options.extract == FillExtraction::kParticles && options.iterations > 0 && !fresh.empty()) {
    // The original points near the holes repel the particles but stay fixed (§4.3).
    Eigen::AlignedBox3f box;
    for (const Eigen::Vector3f& x : fresh) box.extend(x);
    const float r = kRelaxRadius * s;
    std::vector<Eigen::Vector3f> fixed;
    std::vector<Neighbor> nn;
    for (Slot sl : g.vicinity) {
      const Eigen::Vector3f& p = points.positions()[sl];
      if (box.exteriorDistance(p) <= r) fixed.push_back(p);
    }
    ZeroSetRelaxOptions relax;
    relax.radius = r;
    relax.step = kRelaxStep;
    relax.iterations = options.iterations;
    relax.threads = options.threads;
    if (absl::Status st = RelaxOnZeroSet(volume, fixed, relax, interrupter, &fresh); !st.ok()) {
      return st;
    }
    std::erase_if(fresh, [&](const Eigen::Vector3f& x) { return !in_region(x) || !missing(x); });
  }
  // Attributes from the nearest originals, normals from the field.
  std::vector<Neighbor> nn;
  for (const Eigen::Vector3f& x : fresh) {
    index.Knn(x, options.attribute_k, &nn);
    for (Neighbor& n : nn) n.slot = g.SetSlot(n.slot);
    AppendInterpolated(points, nn, x, ZeroSetNormal(volume, x), &edit->added);
  }
  return absl::OkStatus();
}

// Splat radii of the new points of one group (rows [first, edit.added.size())): their spacing
// among the group's originals and the new points, times the originals' radius / spacing.
absl::Status AssignRadii(const PointView& view, const GroupVolume& g, std::size_t first,
                         const FillHolesOptions& options, const Interrupter* interrupter,
                         Edit* edit) {
  const PointSet& points = view.points;
  if (!points.has_radii() || edit->added.size() == first) return absl::OkStatus();
  PointSet combined;
  combined.Reserve(g.vicinity.size() + edit->added.size() - first);
  for (Slot s : g.vicinity) combined.Add(points.positions()[s]);
  std::vector<Slot> rows;
  for (std::size_t i = first; i < edit->added.size(); ++i) {
    rows.push_back(combined.Add(edit->added.positions[i]));
  }
  // Probes of originals with a radius: their estimate against their own radius.
  std::vector<Slot> probes;
  for (std::size_t i = 0; i < kRadiusProbes && i < g.vicinity.size(); ++i) {
    const Slot local =
        static_cast<Slot>(i * g.vicinity.size() / std::min(kRadiusProbes, g.vicinity.size()));
    if (points.radii()[g.vicinity[local]] > 0.0f) probes.push_back(local);
  }
  SplatRadiusOptions radius_options;
  radius_options.k = kRadiusK;
  radius_options.threads = options.threads;
  std::vector<Slot> all = rows;
  all.insert(all.end(), probes.begin(), probes.end());
  absl::StatusOr<std::vector<float>> est =
      EstimateSplatRadii(combined, all, radius_options, interrupter);
  if (!est.ok()) return est.status();
  std::vector<float> ratios;
  for (std::size_t j = 0; j < probes.size(); ++j) {
    const float e = (*est)[rows.size() + j];
    if (e > 0.0f) ratios.push_back(points.radii()[g.vicinity[probes[j]]] / e);
  }
  float scale = 1.0f;
  if (!ratios.empty()) {
    auto mid = ratios.begin() + static_cast<std::ptrdiff_t>(ratios.size() / 2);
    std::nth_element(ratios.begin(), mid, ratios.end());
    scale = *mid;
  }
  for (std::size_t j = 0; j < rows.size(); ++j) edit->added.radii[first + j] = scale * (*est)[j];
  return absl::OkStatus();
}

void FillStats(const FillHolesReport& r, Edit* edit) {
  edit->stats["rims"] = static_cast<double>(r.rims);
  edit->stats["holes"] = static_cast<double>(r.holes);
  edit->stats["too_large"] = static_cast<double>(r.too_large);
  edit->stats["outside"] = static_cast<double>(r.outside);
  edit->stats["filled"] = static_cast<double>(r.filled);
  edit->stats["voxels"] = static_cast<double>(r.voxels);
  edit->stats["unknown"] = static_cast<double>(r.unknown);
  edit->stats["iterations"] = static_cast<double>(r.iterations);
  edit->stats["added"] = static_cast<double>(r.added);
  edit->stats["spacing"] = r.spacing;
  edit->stats["voxel"] = r.voxel;
}

}  // namespace

namespace {

constexpr OptionChoice<FillExtraction> kExtractions[] = {
    {"particles", FillExtraction::kParticles},
    {"mesh", FillExtraction::kMesh},
};

}  // namespace

bool ParseFillExtraction(std::string_view name, FillExtraction* extraction) {
  return ParseChoice(kExtractions, name, extraction);
}

std::string_view FillExtractionName(FillExtraction extraction) {
  return ChoiceName(kExtractions, extraction);
}

const OptionList<FillHolesOptions>& FillHolesOptionList() {
  using O = FillHolesOptions;
  static const auto* const list = new OptionList<O>(
      OptionList<O>()
          .Real("max_size", &O::max_size, OptionRange::OpenClosed(0, O::kMaxSize),
                "the largest hole filled: its diameter (twice the largest distance from the rim's "
                "centre to the rim)")
          .Unit("spacings")
          .Real("voxel", &O::voxel, OptionRange::AtLeast(0),
                "voxel edge of the distance volume; auto (or 0): voxel_scale x the spacing")
          .Unit("world units")
          .AutoAt(0)
          .Real("voxel_scale", &O::voxel_scale,
                OptionRange::Closed(O::kMinVoxelScale, O::kMaxVoxelScale),
                "voxel edge as a multiple of the spacing when voxel is auto")
          .Unit("spacings")
          .Real("band", &O::band, OptionRange::Closed(1, O::kMaxBand),
                "narrow band half-width: voxels with a sample this near keep their MLS distance, "
                "the others are diffused")
          .Unit("voxels")
          .Choice("extract", &O::extract, kExtractions,
                  "zero set to points: particles (relaxed on the zero set, paper 4.3) or mesh "
                  "(the mesher's vertices)")
          .Int("iterations", &O::iterations, OptionRange::Closed(0, O::kMaxIterations),
               "relaxation steps of the particles (extract=particles)")
          .Real("gap", &O::gap, OptionRange::Closed(O::kMinGap, O::kMaxGap),
                "new points only this far or farther from every original point")
          .Unit("spacings")
          .Include(&O::diffusion, DiffusionOptionList(), "")
          .Include(&O::mls, MlsOptionList(), "mls.", {"degree", "shrink", "h", "h_scale", "k"})
          .Narrow("h_scale", OptionRange::OpenClosed(0, 100))
          .Int("normal_k", &O::normal_k, OptionRange::Closed(O::kMinNormalK, O::kMaxNormalK),
               "neighbours of the normal estimate where the scan has no normals")
          .Unit("points")
          .Int("attribute_k", &O::attribute_k, OptionRange::Closed(1, O::kMaxAttributeK),
               "original points blended into a new point's attributes")
          .Unit("points")
          .Int("memory_mib", &O::memory_mib, OptionRange::Closed(1, O::kMaxMemoryMib),
               "memory bound of the request's grids and surfaces; above it RESOURCE_EXHAUSTED")
          .Unit("MiB")
          .Threads(&O::threads));
  return *list;
}

absl::Status Validate(const FillHolesOptions& options) {
  return FillHolesOptionList().Validate(options);
}

const ToolDefinition& FillHolesTool() {
  static const auto* const tool = new ToolDefinition(
      "fill-holes",
      "fills holes up to max_size by diffusing the signed distance to the MLS surface "
      "(paper 5.7); adds points only where points are missing",
      ScopePolicy::kAllByDefault, FillHolesOptionList(),
      [](const ToolInput& in, const FillHolesOptions& options) {
        return FillHolesByDiffusion(in.view, in.scope, options, in.interrupter);
      });
  return *tool;
}

absl::StatusOr<Edit> FillHolesByDiffusion(const PointView& view, const ToolScope& scope,
                                          const FillHolesOptions& options,
                                          const Interrupter* interrupter, FillHolesReport* report) {
  if (WasCancelled(interrupter)) return Cancelled();
  if (absl::Status s = Validate(options); !s.ok()) return s;
  if (absl::Status s = Validate(scope); !s.ok()) return s;
  FillHolesReport local_report;
  FillHolesReport& rep = report != nullptr ? *report : local_report;
  rep = FillHolesReport{};
  Edit edit;
  edit.added = MakeBatchFor(view.points, 0);
  if (view.points.empty()) return edit;
  absl::StatusOr<Plan> plan = MakePlan(view, scope, options, interrupter, &rep);
  if (!plan.ok()) return plan.status();
  for (std::size_t k = 0; k < plan->groups.size(); ++k) {
    absl::StatusOr<GroupVolume> g =
        BuildGroupVolume(view, plan->groups[k], *plan, options, interrupter, &rep, nullptr, 0, 0);
    if (!g.ok()) return g.status();
    const std::size_t first = edit.added.size();
    if (absl::Status s = ExtractGroup(view, *plan, *g, options, interrupter, &rep, &edit);
        !s.ok()) {
      return s;
    }
    if (absl::Status s = AssignRadii(view, *g, first, options, interrupter, &edit); !s.ok()) {
      return s;
    }
    if (WasCancelled(interrupter)) return Cancelled();
    ReportProgress(
        interrupter, kStage,
        0.15 + 0.85 * static_cast<double>(k + 1) / static_cast<double>(plan->groups.size()));
  }
  rep.added = edit.added.size();
  FillStats(rep, &edit);
  ReportProgress(interrupter, kStage, 1.0);
  if (WasCancelled(interrupter)) return Cancelled();  // also a cancel from the last report
  return edit;
}

absl::StatusOr<FillHolesPreview> PreviewFillHoles(const PointView& view, const ToolScope& scope,
                                                  const FillHolesOptions& options,
                                                  const Interrupter* interrupter) {
  if (WasCancelled(interrupter)) return Cancelled();
  if (absl::Status s = Validate(options); !s.ok()) return s;
  if (absl::Status s = Validate(scope); !s.ok()) return s;
  FillHolesPreview preview;
  if (view.points.empty()) return preview;
  absl::StatusOr<Plan> plan = MakePlan(view, scope, options, interrupter, &preview.report);
  if (!plan.ok()) return plan.status();
  for (const Group& group : plan->groups) {
    const DetectedRim& hole = plan->holes[group.holes.front()];
    // The axis closest to the hole's tangent plane: its slice cuts across the surface.
    int axis = 0;
    for (int a = 1; a < 3; ++a) {
      if (std::abs(hole.normal[a]) < std::abs(hole.normal[axis])) axis = a;
    }
    const int index = static_cast<int>(std::floor(hole.center[axis] / plan->voxel + 0.5f));
    FillHolesPreview::Group out;
    out.center = view.points.ToWorld(hole.center);
    absl::StatusOr<GroupVolume> g = BuildGroupVolume(view, group, *plan, options, interrupter,
                                                     &preview.report, &out.band, axis, index);
    if (!g.ok()) return g.status();
    out.diffused = g->volume.Slice(axis, index);
    preview.groups.push_back(std::move(out));
  }
  return preview;
}

}  // namespace scanclean
