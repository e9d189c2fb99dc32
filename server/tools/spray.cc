#include "server/tools/spray.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <bit>
#include <cmath>
#include <limits>
#include <numbers>
#include <random>
#include <span>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/core/boundary.h"
#include "server/core/cell_size.h"
#include "server/core/hash_grid.h"
#include "server/core/interpolate.h"
#include "server/core/kd_index.h"
#include "server/core/mix.h"
#include "server/core/parallel.h"
#include "server/core/plane_fit.h"
#include "server/core/splat_radii.h"
#include "server/tools/tool_definition.h"

namespace scanclean {
namespace {

// Points near the brush whose spacing sizes the vicinity.
constexpr std::size_t kProbes = 32;
// Neighbours of the spacing estimates, as the `radii` tool's default (paper §5.6 radii).
constexpr int kSpacingK = 8;
// Radii above this multiple of the vicinity's median radius count as the cap in the guarded
// coverage test (rim points of a hole; docs/tools/spray.md).
constexpr float kRadiusCap = 1.3f;
// The splat guard of the guarded test, as a multiple of each original neighbour's radius: for
// a candidate well in the open (beyond a boundary of the sampling, see FrontDepth) and for one
// level with or behind the boundary, or surrounded by samples (docs/tools/spray.md).
constexpr float kOpenGuard = 0.8f;
constexpr float kClosedGuard = 1.4f;
// How far (in median splat radii) a candidate must lie in front of every one of its nearest
// original points, along the middle of their largest angular gap, for the open guard; the
// guard falls linearly from kClosedGuard at depth 0 to kOpenGuard at this depth.
constexpr float kOpenDepth = 0.6f;
// The guarded test's distance from the points accepted earlier in the same request, in
// spacings of the vicinity: a candidate nearer than this to one of them counts as covered.
// Eq. 8 alone averages over the k nearest, so late in the farthest-point order, when a
// request fills the last gaps, it accepted candidates down to a tenth of a spacing from an
// earlier new point (two points on one spot; docs/tools/spray.md).
constexpr float kFreshGap = 0.25f;
// The boundary test looks at this many times the coverage test's k nearest original points:
// enough to see the rim points beside a notch of a ragged rim.
constexpr int kRimNeighbourFactor = 2;
// Candidates between two cancellation polls of the acceptance loop.
constexpr std::size_t kPollEvery = 64;

// `value` folded into a running hash state.
std::uint64_t MixIn(std::uint64_t state, std::uint64_t value) {
  return SplitMix64(state ^ SplitMix64(value));
}

// The seed of a request: the given one, or one derived from the brush and the set's state.
std::uint64_t RequestSeed(const SprayOptions& options, const Brush& brush, const PointSet& set) {
  if (options.seed != 0) return options.seed;
  std::uint64_t s = MixIn(0x5350524159ull, static_cast<std::uint64_t>(brush.shape));
  for (int i = 0; i < 3; ++i) {
    s = MixIn(s, std::bit_cast<std::uint64_t>(brush.center[i]));
    s = MixIn(s, std::bit_cast<std::uint64_t>(brush.half_extents[i]));
  }
  for (double q :
       {brush.rotation.w(), brush.rotation.x(), brush.rotation.y(), brush.rotation.z()}) {
    s = MixIn(s, std::bit_cast<std::uint64_t>(q));
  }
  s = MixIn(s, set.next_id());
  s = MixIn(s, set.size());
  return s == 0 ? 1 : s;
}

// Uniform in [-1, 1) from the raw generator (std:: distributions are implementation-defined).
double Symmetric(std::mt19937_64& rng) {
  return 2.0 * (static_cast<double>(rng() >> 11) * 0x1.0p-53) - 1.0;
}

// `count` candidates uniform in the brush volume, in the local frame of `origin`.
std::vector<Eigen::Vector3f> DrawCandidates(const Brush& brush, const Eigen::Vector3d& origin,
                                            int count, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  const Eigen::Matrix3d rotation = brush.rotation.normalized().toRotationMatrix();
  std::vector<Eigen::Vector3f> out;
  out.reserve(static_cast<std::size_t>(count));
  for (int i = 0; i < count; ++i) {
    Eigen::Vector3d u;
    do {
      u = Eigen::Vector3d(Symmetric(rng), Symmetric(rng), Symmetric(rng));
    } while (brush.shape == BrushShape::kEllipsoid && u.squaredNorm() > 1.0);
    const Eigen::Vector3d world = brush.center + rotation * u.cwiseProduct(brush.half_extents);
    out.push_back((world - origin).cast<float>());
  }
  return out;
}

float Median(std::vector<float> values) {
  if (values.empty()) return 0.0f;
  auto mid = values.begin() + static_cast<std::ptrdiff_t>(values.size() / 2);
  std::nth_element(values.begin(), mid, values.end());
  return *mid;
}

// Mean distance to the up to kSpacingK nearest points at a positive distance, from the grid
// (within `max_radius`), or a negative value when there is none.
float GridSpacing(const PointSet& points, const HashGrid& grid, const Eigen::Vector3f& p,
                  float max_radius, std::vector<Neighbor>* nn) {
  grid.KnnSearch(points, p, kSpacingK + 1, max_radius, nn);
  double sum = 0.0;
  int n = 0;
  for (const Neighbor& m : *nn) {
    if (!(m.dist2 > 0.0f) || n == kSpacingK) continue;
    sum += std::sqrt(static_cast<double>(m.dist2));
    ++n;
  }
  return n == 0 ? -1.0f : static_cast<float>(sum / n);
}

// Moves every candidate along the normal of the least-squares plane of the samples inside
// the brush onto that plane (no change with fewer than 3 such samples or a degenerate
// spread). The MLS projection (§4.2) then starts next to the sheet the brush touches: from a
// candidate deep inside a thin part, the reference-plane iteration can settle on a spurious
// sheet between two faces, whose support it sees on both sides. The candidates' density along
// the surface stays that of the brush volume seen along the plane's normal.
void PlaceOnSamplePlane(std::span<const Eigen::Vector3f> samples, const BrushVolume& volume,
                        std::vector<Eigen::Vector3f>* candidates) {
  std::vector<Eigen::Vector3d> inside;
  for (const Eigen::Vector3f& q : samples) {
    if (volume.Contains(q)) inside.push_back(q.cast<double>());
  }
  if (inside.size() < 3) return;
  const PlaneFit plane = FitPlane(inside);
  if (plane.dimension < 2) return;
  const Eigen::Vector3d& normal = plane.normal;
  for (Eigen::Vector3f& c : *candidates) {
    const Eigen::Vector3d x = c.cast<double>();
    c = (x - normal.dot(x - plane.centroid) * normal).cast<float>();
  }
}

// The guard multiple for a candidate `depth` in front of its nearest original points (see
// FrontDepth), with `full` the depth of the fully open guard.
float GuardFor(float depth, float full) {
  if (!(depth > 0.0f)) return kClosedGuard;
  if (!(full > 0.0f) || depth >= full) return kOpenGuard;
  return kClosedGuard + (kOpenGuard - kClosedGuard) * (depth / full);
}

}  // namespace

namespace {

constexpr OptionChoice<SprayCoverageTest> kCoverageTests[] = {
    {"guarded", SprayCoverageTest::kGuarded},
    {"mean", SprayCoverageTest::kMean},
};

}  // namespace

bool ParseSprayCoverageTest(std::string_view name, SprayCoverageTest* test) {
  return ParseChoice(kCoverageTests, name, test);
}

std::string_view SprayCoverageTestName(SprayCoverageTest test) {
  return ChoiceName(kCoverageTests, test);
}

const OptionList<SprayOptions>& SprayOptionList() {
  static const auto* const list = new OptionList<SprayOptions>(
      OptionList<SprayOptions>()
          .Int("count", &SprayOptions::count, OptionRange::Closed(1, SprayOptions::kMaxCount),
               "random candidates per request")
          .Unit("points")
          .Int("k", &SprayOptions::k, OptionRange::Closed(SprayOptions::kMinK, SprayOptions::kMaxK),
               "neighbours of the coverage test")
          .Unit("points")
          .Seed("seed", &SprayOptions::seed,
                "candidate seed; auto (or 0): derived from the brush, the set's size and its next "
                "point id")
          .AutoAt(0)
          .Choice("test", &SprayOptions::test, kCoverageTests,
                  "coverage test: guarded (paper eq. 8 and outside every neighbour's splat) or "
                  "mean (eq. 8 alone)")
          .Include(&SprayOptions::mls, MlsOptionList(), "mls.",
                   {"degree", "shrink", "h", "h_scale"})
          .Help("h",
                "MLS Gaussian scale; auto (or 0): h_scale x the spacing at the brush, one h for "
                "the request")
          .Help("h_scale",
                "the request's h as a multiple of the spacing at the brush (its 32 nearest "
                "points' mean distance to their 8 nearest)")
          .Narrow("h_scale", OptionRange::OpenClosed(0, 100))
          .Threads(&SprayOptions::threads));
  return *list;
}

absl::Status Validate(const SprayOptions& options) { return SprayOptionList().Validate(options); }

const ToolDefinition& SprayTool() {
  static const auto* const tool = new ToolDefinition(
      "spray",
      "MLS spray can: adds points inside the brush on the MLS surface where splat coverage is "
      "low, r/d < 1 (paper 5.6)",
      ScopePolicy::kBrush, SprayOptionList(), [](const ToolInput& in, const SprayOptions& options) {
        return SprayPoints(in.view, in.scope.brush, options, in.interrupter);
      });
  return *tool;
}

namespace {

// The counts of a request as the Edit's stats, so that every client sees them: an empty brush
// (vicinity 0) and a surface already covered (covered = candidates) both add nothing.
void AddStats(const SprayReport& rep, Edit* edit) {
  edit->stats["vicinity"] = static_cast<double>(rep.vicinity);
  edit->stats["candidates"] = static_cast<double>(rep.candidates);
  edit->stats["unprojected"] = static_cast<double>(rep.unprojected);
  edit->stats["outside"] = static_cast<double>(rep.outside);
  edit->stats["covered"] = static_cast<double>(rep.covered);
  edit->stats["added"] = static_cast<double>(rep.added);
  edit->stats["spacing"] = rep.spacing;
  edit->stats["h"] = rep.h;
}

// SprayPoints without the stats (it returns early in several places).
absl::StatusOr<Edit> SprayPointsOnce(const PointView& view, const Brush& brush,
                                     const SprayOptions& options, const Interrupter* interrupter,
                                     SprayReport& rep);

}  // namespace

absl::StatusOr<Edit> SprayPoints(const PointView& view, const Brush& brush,
                                 const SprayOptions& options, const Interrupter* interrupter,
                                 SprayReport* report) {
  SprayReport local_report;
  SprayReport& rep = report != nullptr ? *report : local_report;
  rep = SprayReport{};
  absl::StatusOr<Edit> edit = SprayPointsOnce(view, brush, options, interrupter, rep);
  if (edit.ok()) AddStats(rep, &*edit);
  return edit;
}

namespace {

absl::StatusOr<Edit> SprayPointsOnce(const PointView& view, const Brush& brush,
                                     const SprayOptions& options, const Interrupter* interrupter,
                                     SprayReport& rep) {
  if (WasCancelled(interrupter)) return absl::CancelledError("spray cancelled");
  if (absl::Status s = Validate(options); !s.ok()) return s;
  if (absl::Status s = Validate(brush); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("brush: ", s.message()));
  }
  const PointSet& points = view.points;
  const HashGrid& grid = view.grid;
  const auto positions = points.positions();
  Edit edit;
  if (points.empty()) return edit;

  const BrushVolume volume(brush, points.origin());
  const Eigen::AlignedBox3f& box = volume.local_bounds();
  const Eigen::Vector3f center = box.center();
  const float cell = grid.cell_size();

  // 1. The local spacing, from the points nearest to the brush centre.
  std::vector<Slot> near;
  for (Slot s : SlotsNear(points, grid, box, 2.0f * cell)) {
    if (positions[s].allFinite()) near.push_back(s);
  }
  if (near.empty()) return edit;  // nothing near the brush: vicinity 0
  auto closer = [&](Slot a, Slot b) {
    const float da = (positions[a] - center).squaredNorm();
    const float db = (positions[b] - center).squaredNorm();
    return da < db || (da == db && a < b);
  };
  const std::size_t probe_count = std::min(kProbes, near.size());
  std::partial_sort(near.begin(), near.begin() + static_cast<std::ptrdiff_t>(probe_count),
                    near.end(), closer);
  near.resize(probe_count);
  std::sort(near.begin(), near.end());
  std::vector<float> probe_spacing;
  {
    std::vector<Neighbor> nn;
    for (Slot s : near) {
      const float d = GridSpacing(points, grid, positions[s], cell, &nn);
      if (d > 0.0f) probe_spacing.push_back(d);
    }
  }
  float spacing = Median(probe_spacing);
  if (!(spacing > 0.0f) || !std::isfinite(spacing)) spacing = cell / kCellSizeFactor;
  rep.spacing = spacing;

  // One Gaussian scale for the whole request (paper §4.2 allows a global h): h_scale times
  // the spacing of the brush's vicinity, unless the caller fixed h. A per-candidate adaptive
  // h would grow to the hole's radius at a candidate inside a hole, and its support would
  // then reach across the creases around the hole (docs/tools/spray.md).
  MlsOptions mls = options.mls;
  if (!(mls.h > 0.0)) mls.h = mls.h_scale * static_cast<double>(spacing);
  rep.h = static_cast<float>(mls.h);

  // 2. The vicinity: MLS support around the brush, and room for the coverage neighbourhoods.
  const float reach =
      2.0f *
      std::sqrt(static_cast<float>(std::max(options.k, kSpacingK)) / std::numbers::pi_v<float>) *
      spacing;
  const float margin = std::max(MlsSupportMargin(mls, spacing), 2.0f * reach);
  std::vector<Slot> vicinity;
  for (Slot s : SlotsNear(points, grid, box, margin)) {
    if (positions[s].allFinite()) vicinity.push_back(s);
  }
  absl::StatusOr<MlsSurface> surface = MlsSurface::Build(points, vicinity, mls, options.threads);
  if (!surface.ok()) return surface.status();
  rep.vicinity = surface->size();
  if (surface->size() == 0) return edit;
  auto vicinity_index = [&](Slot s) {
    return static_cast<std::size_t>(std::lower_bound(vicinity.begin(), vicinity.end(), s) -
                                    vicinity.begin());
  };
  if (WasCancelled(interrupter)) return absl::CancelledError("spray cancelled");

  // 3. Splat radii of the vicinity: the set's where defined, else estimated over the vicinity.
  // The spacing of the probes relates the set's radii to the spacing (their scale).
  PointSet vicinity_set;
  vicinity_set.Reserve(vicinity.size());
  for (Slot s : vicinity) vicinity_set.Add(positions[s]);
  std::vector<float> radius(vicinity.size(), 0.0f);
  std::vector<bool> estimated(vicinity.size(), false);
  std::vector<Slot> to_estimate;
  for (std::size_t i = 0; i < vicinity.size(); ++i) {
    const float r = points.has_radii() ? points.radii()[vicinity[i]] : 0.0f;
    if (r > 0.0f && std::isfinite(r)) {
      radius[i] = r;
    } else {
      estimated[i] = true;
      to_estimate.push_back(static_cast<Slot>(i));
    }
  }
  rep.radii_estimated = to_estimate.size();
  std::vector<Slot> probe_rows;
  for (Slot s : near) {
    const std::size_t i = vicinity_index(s);
    if (i < vicinity.size() && vicinity[i] == s && !estimated[i]) {
      probe_rows.push_back(static_cast<Slot>(i));
    }
  }
  SplatRadiusOptions spacing_options;
  spacing_options.k = kSpacingK;
  spacing_options.scale = 1.0f;
  spacing_options.threads = options.threads;
  float radius_scale = 1.0f;  // radius / spacing of the set's points near the brush
  {
    std::vector<Slot> rows = to_estimate;
    rows.insert(rows.end(), probe_rows.begin(), probe_rows.end());
    std::sort(rows.begin(), rows.end());
    if (!rows.empty()) {
      absl::StatusOr<std::vector<float>> est =
          EstimateSplatRadii(vicinity_set, rows, spacing_options, interrupter);
      if (!est.ok()) return est.status();
      std::vector<float> ratios;
      for (std::size_t j = 0; j < rows.size(); ++j) {
        const std::size_t i = rows[j];
        if (estimated[i]) {
          radius[i] = (*est)[j];
        } else if ((*est)[j] > 0.0f) {
          ratios.push_back(radius[i] / (*est)[j]);
        }
      }
      if (!ratios.empty()) radius_scale = Median(std::move(ratios));
    }
  }

  // The guarded test caps the radii at kRadiusCap x their median over the vicinity: a point on
  // the rim of a hole has all its neighbours on one side, so its spacing-based radius is
  // inflated and its splat reaches into the hole although nothing there is sampled.
  const float median_radius = radius.empty() ? 0.0f : Median(radius);
  if (options.test == SprayCoverageTest::kGuarded && !radius.empty()) {
    const float cap = kRadiusCap * median_radius;
    for (float& r : radius) r = std::min(r, cap);
  }

  // 4. Candidates, placed on the plane of the samples in the brush and projected in parallel.
  std::vector<Eigen::Vector3f> candidates =
      DrawCandidates(brush, points.origin(), options.count, RequestSeed(options, brush, points));
  rep.candidates = candidates.size();
  PlaceOnSamplePlane(vicinity_set.positions(), volume, &candidates);
  absl::StatusOr<std::vector<MlsProjection>> projected =
      ProjectAll(*surface, candidates, {}, options.threads, interrupter, &rep.mls);
  if (!projected.ok()) return projected.status();

  // 5. Acceptance, most uncovered first; accepted points join the neighbourhoods at once.
  PointSet accepted;
  HashGrid accepted_grid(std::max(4.0f * spacing, std::numeric_limits<float>::min()));
  std::vector<float> accepted_radius;
  const float far = box.diagonal().norm() + 2.0f * margin;
  edit.added = MakeBatchFor(points, 0);
  std::vector<Neighbor> fresh, interpolated;
  std::vector<Eigen::Vector3f> neighbour_positions;
  std::vector<float> angles;
  // The most uncovered candidate first, farthest-point style: each step takes the remaining
  // candidate farthest from every original point and every point accepted so far (ties to the
  // lower candidate index), so a hole fills from its middle outwards, its rim band is judged
  // with the points already added inside it, and the new points spread evenly. Keys only
  // shrink, so a max-heap with stale entries re-pushed on pop gives that order exactly.
  // Every projected candidate's rim_k nearest original points (in parallel), over a tree of
  // the vicinity (Neighbor::slot: the vicinity index; the vicinity is in slot order, so ties
  // break as over the set); their first k are the coverage test's neighbours.
  const std::size_t rim_k = static_cast<std::size_t>(kRimNeighbourFactor * options.k);
  KdIndex vicinity_tree;
  if (absl::Status s = vicinity_tree.Build(vicinity_set.positions()); !s.ok()) return s;
  std::vector<Neighbor> rims(projected->size() * rim_k);
  std::vector<std::uint32_t> rim_count(projected->size(), 0);
  std::vector<float> key(projected->size(), -1.0f);  // squared distance; -1: not projected
  if (!ParallelFor(projected->size(), 64, options.threads, interrupter,
                   [&](std::size_t begin, std::size_t end) {
                     std::vector<Neighbor> found;
                     for (std::size_t c = begin; c < end; ++c) {
                       const MlsProjection& proj = (*projected)[c];
                       if (proj.outcome == MlsOutcome::kUnchanged || !proj.position.allFinite()) {
                         continue;
                       }
                       vicinity_tree.Knn(proj.position, static_cast<int>(rim_k), &found);
                       std::copy(found.begin(), found.end(), rims.begin() + c * rim_k);
                       rim_count[c] = static_cast<std::uint32_t>(found.size());
                       if (!found.empty()) key[c] = found[0].dist2;
                     }
                   })) {
    return absl::CancelledError("spray cancelled");
  }
  using Entry = std::pair<float, std::uint32_t>;
  auto later = [](const Entry& a, const Entry& b) {
    return a.first < b.first || (a.first == b.first && a.second > b.second);
  };
  std::vector<Entry> heap;
  heap.reserve(key.size());
  for (std::size_t c = 0; c < key.size(); ++c)
    heap.emplace_back(key[c], static_cast<std::uint32_t>(c));
  std::make_heap(heap.begin(), heap.end(), later);
  std::vector<std::uint8_t> done(key.size(), 0);
  if (WasCancelled(interrupter)) return absl::CancelledError("spray cancelled");
  for (std::size_t popped = 0; !heap.empty(); ++popped) {
    if (popped % kPollEvery == 0 && WasCancelled(interrupter)) {
      return absl::CancelledError("spray cancelled");
    }
    std::pop_heap(heap.begin(), heap.end(), later);
    const auto [entry_key, entry_c] = heap.back();
    heap.pop_back();
    const std::size_t c = entry_c;
    if (entry_key != key[c]) {  // the key shrank since this entry was pushed
      heap.emplace_back(key[c], entry_c);
      std::push_heap(heap.begin(), heap.end(), later);
      continue;
    }
    done[c] = 1;
    const MlsProjection& proj = (*projected)[c];
    const Eigen::Vector3f& p = proj.position;
    if (proj.outcome == MlsOutcome::kUnchanged || !p.allFinite()) {
      ++rep.unprojected;
      continue;
    }
    if (!volume.Contains(p)) {
      ++rep.outside;
      continue;
    }
    const std::span<const Neighbor> rim(rims.data() + c * rim_k, rim_count[c]);
    const std::span<const Neighbor> original =
        rim.first(std::min(rim.size(), static_cast<std::size_t>(options.k)));
    const float bound = original.size() == static_cast<std::size_t>(options.k)
                            ? std::sqrt(original.back().dist2)
                            : far;
    fresh.clear();
    if (accepted.size() > 0) accepted_grid.KnnSearch(accepted, p, options.k, bound, &fresh);

    // The guard's multiple of the neighbours' radii: lower in the open past a boundary of the
    // sampling, where the rim's splats reach into the hole over nothing sampled.
    float guard = kClosedGuard;
    if (options.test == SprayCoverageTest::kGuarded) {
      neighbour_positions.clear();
      for (const Neighbor& n : rim) {
        neighbour_positions.push_back(vicinity_set.positions()[n.slot]);
      }
      guard = GuardFor(FrontDepth(p, proj.normal, neighbour_positions, &angles),
                       kOpenDepth * median_radius);
    }
    // Outside every original neighbour's splat and kFreshGap from every new point (kGuarded).
    bool uncovered = true;
    for (const Neighbor& n : original) {
      const float r = radius[n.slot];
      if (!(n.dist2 > guard * guard * r * r)) uncovered = false;
    }
    const float fresh_gap = kFreshGap * spacing;
    if (!fresh.empty() && !(fresh[0].dist2 > fresh_gap * fresh_gap)) uncovered = false;
    // Eq. 8 over the k nearest of both lists.
    double distance_sum = 0.0, radius_sum = 0.0;
    std::size_t used = 0, i = 0, j = 0;
    while (used < static_cast<std::size_t>(options.k) &&
           (i < original.size() || j < fresh.size())) {
      const bool take_original =
          j >= fresh.size() || (i < original.size() && original[i].dist2 <= fresh[j].dist2);
      if (take_original) {
        distance_sum += std::sqrt(static_cast<double>(original[i].dist2));
        radius_sum += radius[original[i].slot];
        ++i;
      } else {
        distance_sum += std::sqrt(static_cast<double>(fresh[j].dist2));
        radius_sum += accepted_radius[fresh[j].slot];
        ++j;
      }
      ++used;
    }
    const bool sparse = distance_sum > 0.0 && radius_sum < distance_sum;  // r̄/d̄ < 1
    const bool accept = sparse && (options.test == SprayCoverageTest::kMean || uncovered);
    if (!accept) {
      ++rep.covered;
      continue;
    }
    for (std::size_t other = 0; other < key.size(); ++other) {
      if (done[other] == 0 && key[other] > 0.0f) {
        key[other] = std::min(key[other], ((*projected)[other].position - p).squaredNorm());
      }
    }
    const Slot slot = accepted.Add(p);
    accepted_grid.Insert(slot, p);
    accepted_radius.push_back(median_radius);
    interpolated.assign(original.begin(), original.end());
    for (Neighbor& n : interpolated) n.slot = vicinity[n.slot];  // back to the set's slots
    AppendInterpolated(points, interpolated, p, proj.normal, &edit.added);
  }
  rep.added = edit.added.size();

  // 6. Radii of the new points from their spacing among the vicinity and each other.
  if (points.has_radii() && !edit.added.empty()) {
    PointSet combined;
    combined.Reserve(vicinity.size() + accepted.size());
    for (const Eigen::Vector3f& q : vicinity_set.positions()) combined.Add(q);
    std::vector<Slot> rows;
    for (const Eigen::Vector3f& q : accepted.positions()) rows.push_back(combined.Add(q));
    absl::StatusOr<std::vector<float>> est =
        EstimateSplatRadii(combined, rows, spacing_options, interrupter);
    if (!est.ok()) return est.status();
    for (std::size_t a = 0; a < rows.size(); ++a) edit.added.radii[a] = radius_scale * (*est)[a];
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("spray cancelled");
  return edit;
}

}  // namespace

}  // namespace scanclean
