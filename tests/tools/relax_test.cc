#include "server/tools/relax.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <string>
#include <string_view>
#include <vector>

#include "server/core/edit.h"
#include "server/core/sample_scan.h"
#include "server/core/splat_radii.h"
#include "server/tools/registry.h"
#include "server/tools/scope.h"
#include "tests/tools/tool_test_util.h"

namespace scanclean {
namespace {

using testing::ViewFixture;

std::vector<Slot> AllSlots(const ViewFixture& f) { return ResolveScope(f.view(), ToolScope{}); }

std::vector<Slot> BrushSlots(const ViewFixture& f, const Brush& brush) {
  ToolScope scope;
  scope.kind = ToolScope::Kind::kBrush;
  scope.brush = brush;
  return ResolveScope(f.view(), scope);
}

Brush Box(const Eigen::Vector3d& center, const Eigen::Vector3d& half) {
  Brush brush;
  brush.shape = BrushShape::kBox;
  brush.center = center;
  brush.half_extents = half;
  return brush;
}

// `set` with `edit` applied (a copy).
PointSet Applied(const PointSet& set, const Edit& edit) {
  PointSet out = set;
  absl::StatusOr<Delta> delta = MakeDelta(out, edit);
  EXPECT_TRUE(delta.ok()) << delta.status();
  if (delta.ok()) {
    EXPECT_TRUE(ApplyDelta(*delta, &out).ok());
  }
  return out;
}

// Distance from the point at `slot` to its nearest other live point (brute force).
double NearestDistance(const PointSet& set, Slot slot) {
  double best = std::numeric_limits<double>::infinity();
  const Eigen::Vector3f& p = set.positions()[slot];
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (s == slot || !set.is_live(s)) continue;
    best = std::min(best, static_cast<double>((set.positions()[s] - p).norm()));
  }
  return best;
}

struct SpacingStats {
  double mean = 0, cv = 0, min = 0;
};

// Nearest-neighbour spacing of the points `ids` (NN among every live point of `set`).
SpacingStats Spacing(const PointSet& set, const std::vector<PointId>& ids) {
  std::vector<double> d;
  for (PointId id : ids) d.push_back(NearestDistance(set, set.SlotOf(id)));
  SpacingStats s;
  double sum = 0, sum2 = 0;
  s.min = std::numeric_limits<double>::infinity();
  for (double v : d) {
    sum += v;
    sum2 += v * v;
    s.min = std::min(s.min, v);
  }
  s.mean = sum / d.size();
  s.cv = std::sqrt(std::max(0.0, sum2 / d.size() - s.mean * s.mean)) / s.mean;
  return s;
}

std::vector<PointId> IdsOf(const PointSet& set, std::span<const Slot> slots) {
  std::vector<PointId> ids;
  for (Slot s : slots) ids.push_back(set.id(s));
  return ids;
}

// An unevenly sampled square [-1, 1]^2 in the plane z = 0: density rising 4x from -x to +x,
// plus tight clumps, and Gaussian noise of `sigma` along z. Colours encode x.
PointSet UnevenPlane(int n, int clumps, double sigma, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1.0, 1.0), accept(0.0, 1.0);
  std::normal_distribution<double> gauss;
  PointSet set;
  set.EnableColors();
  auto add = [&](double x, double y) {
    const Slot s = set.Add(Eigen::Vector3f(x, y, sigma * gauss(rng)));
    const auto c = static_cast<std::uint8_t>(std::clamp((x + 1.0) * 127.5, 0.0, 255.0));
    set.mutable_colors()[s] = Rgba{c, 0, static_cast<std::uint8_t>(255 - c), 255};
  };
  while (static_cast<int>(set.size()) < n) {
    const double x = u(rng), y = u(rng);
    if (accept(rng) * 4.0 < 1.0 + 1.5 * (x + 1.0)) add(x, y);
  }
  const double spacing = 2.0 / std::sqrt(static_cast<double>(n));
  for (int c = 0; c < clumps; ++c) {
    const double cx = 0.8 * u(rng), cy = 0.8 * u(rng);
    for (int i = 0; i < 12; ++i)
      add(cx + 0.15 * spacing * gauss(rng), cy + 0.15 * spacing * gauss(rng));
  }
  return set;
}

double RmsZ(const PointSet& set, const std::vector<PointId>& ids) {
  double sum = 0;
  for (PointId id : ids) {
    const double z = set.positions()[set.SlotOf(id)].z();
    sum += z * z;
  }
  return std::sqrt(sum / ids.size());
}

double RmsSphere(const PointSet& set, const std::vector<PointId>& ids) {
  double sum = 0;
  for (PointId id : ids) {
    const double e = set.ToWorld(set.positions()[set.SlotOf(id)]).norm() - 1.0;
    sum += e * e;
  }
  return std::sqrt(sum / ids.size());
}

// --- 1. Analytic references -------------------------------------------------------------

TEST(RelaxTest, EvensOutAnUnevenPlaneAndStaysOnIt) {
  const double spacing = 2.0 / std::sqrt(6000.0);
  ViewFixture f(UnevenPlane(6000, 40, 0.05 * spacing, 1));
  const Brush brush = Box({0, 0, 0}, {0.6, 0.6, 0.5});
  const std::vector<Slot> slots = BrushSlots(f, brush);
  ASSERT_GT(slots.size(), 1500u);
  const std::vector<PointId> ids = IdsOf(f.points, slots);
  RelaxStats stats;
  absl::StatusOr<Edit> edit = RelaxPoints(f.view(), slots, RelaxOptions{}, nullptr, &stats);
  ASSERT_TRUE(edit.ok()) << edit.status();
  ASSERT_EQ(edit->changed.size(), slots.size());
  const PointSet after = Applied(f.points, *edit);
  const SpacingStats s0 = Spacing(f.points, ids), s1 = Spacing(after, ids);
  const double rms0 = RmsZ(f.points, ids), rms1 = RmsZ(after, ids);
  std::printf(
      "plane: n=%zu r=%.4f spacing=%.4f fixed=%zu cv %.3f -> %.3f, min %.5f -> %.5f, "
      "rms %.6f -> %.6f\n",
      slots.size(), stats.radius, stats.spacing, stats.fixed, s0.cv, s1.cv, s0.min, s1.min, rms0,
      rms1);
  EXPECT_LE(s1.cv, 0.5 * s0.cv);
  EXPECT_LE(rms1, 1.1 * rms0);
  // The spacing estimate is the square root of the area per point of the region.
  EXPECT_NEAR(stats.spacing, spacing, 0.35 * spacing);
  EXPECT_NEAR(stats.radius, 1.5 * stats.spacing, 1e-6);
}

TEST(RelaxTest, EvensOutAnUnevenSphereAndStaysOnIt) {
  SampleScanOptions scan;
  scan.shape = SampleShape::kSphere;
  scan.points = 4000;
  scan.density_variation = 2.0;
  scan.noise = 0.002;
  scan.normals = true;
  absl::StatusOr<PointSet> sphere = MakeSampleScan(scan);
  ASSERT_TRUE(sphere.ok());
  ViewFixture f(*std::move(sphere));
  const std::vector<Slot> slots = AllSlots(f);
  const std::vector<PointId> ids = IdsOf(f.points, slots);
  absl::StatusOr<Edit> edit = RelaxPoints(f.view(), slots, RelaxOptions{});
  ASSERT_TRUE(edit.ok()) << edit.status();
  const PointSet after = Applied(f.points, *edit);
  const SpacingStats s0 = Spacing(f.points, ids), s1 = Spacing(after, ids);
  const double rms0 = RmsSphere(f.points, ids), rms1 = RmsSphere(after, ids);
  std::printf("sphere: n=%zu cv %.3f -> %.3f, min %.5f -> %.5f, rms %.6f -> %.6f\n", slots.size(),
              s0.cv, s1.cv, s0.min, s1.min, rms0, rms1);
  EXPECT_LE(s1.cv, 0.5 * s0.cv);
  EXPECT_LE(rms1, 1.1 * rms0);
  // Normals come from the MLS surface: radial and outward (oriented by the old normals).
  for (PointId id : ids) {
    const Slot s = after.SlotOf(id);
    const Eigen::Vector3d p = after.ToWorld(after.positions()[s]).normalized();
    ASSERT_GT(after.normals()[s].cast<double>().dot(p), 0.99) << id;
  }
}

// --- 2. Properties ------------------------------------------------------------------------

TEST(RelaxTest, MinimumSpacingRisesAndFixedNeighboursStayPut) {
  const double spacing = 2.0 / std::sqrt(4000.0);
  ViewFixture f(UnevenPlane(4000, 30, 0.02 * spacing, 2));
  const std::vector<Slot> slots = BrushSlots(f, Box({0.1, -0.1, 0}, {0.5, 0.4, 0.5}));
  ASSERT_GT(slots.size(), 500u);
  const std::vector<PointId> ids = IdsOf(f.points, slots);
  RelaxStats stats;
  absl::StatusOr<Edit> edit = RelaxPoints(f.view(), slots, RelaxOptions{}, nullptr, &stats);
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_GT(stats.fixed, 0u);
  const PointSet after = Applied(f.points, *edit);
  const SpacingStats s0 = Spacing(f.points, ids), s1 = Spacing(after, ids);
  EXPECT_GT(s1.min, 3.0 * s0.min);
  EXPECT_GT(s1.min, 0.3 * stats.radius);
  // Every changed point is a scope point, and nothing else moved.
  std::vector<PointId> sorted_ids = ids;
  std::sort(sorted_ids.begin(), sorted_ids.end());
  std::vector<PointId> changed = edit->changed.ids;
  std::sort(changed.begin(), changed.end());
  EXPECT_EQ(changed, sorted_ids);
  for (Slot s = 0; s < f.points.slot_count(); ++s) {
    if (std::binary_search(sorted_ids.begin(), sorted_ids.end(), f.points.id(s))) continue;
    ASSERT_EQ(after.positions()[after.SlotOf(f.points.id(s))], f.points.positions()[s]);
  }
  // Colours are interpolated from nearby originals: the x-ramp survives.
  for (std::size_t i = 0; i < edit->changed.size(); ++i) {
    const double x = edit->changed.positions[i].x();
    EXPECT_NEAR(edit->changed.colors[i].r, (x + 1.0) * 127.5, 12.0);
    EXPECT_EQ(edit->changed.colors[i].r + edit->changed.colors[i].b, 255);
  }
}

TEST(RelaxTest, RelaxedPointsStayInsideTheRingOfFixedNeighbours) {
  const double spacing = 2.0 / std::sqrt(4000.0);
  ViewFixture f(UnevenPlane(4000, 20, 0.0, 3));
  const Brush brush = Box({0, 0, 0}, {0.3, 0.3, 0.5});
  const std::vector<Slot> slots = BrushSlots(f, brush);
  absl::StatusOr<Edit> edit = RelaxPoints(f.view(), slots, RelaxOptions{});
  ASSERT_TRUE(edit.ok());
  for (const Eigen::Vector3f& p : edit->changed.positions) {
    EXPECT_LE(std::abs(p.x()), 0.3 + 2.0 * spacing);
    EXPECT_LE(std::abs(p.y()), 0.3 + 2.0 * spacing);
    EXPECT_NEAR(p.z(), 0.0, 1e-4);  // a plane's MLS surface is the plane
  }
}

// Scope all on an open square: nothing holds the border, and the outermost particles are
// pushed outwards each step. A step that would leave every original point farther than half
// its local spacing is refused, so the border stays where it was scanned.
TEST(RelaxTest, AnOpenBorderIsNotPushedOffTheScannedSurface) {
  const double spacing = 2.0 / std::sqrt(4000.0);
  ViewFixture f(UnevenPlane(4000, 0, 0.0, 4));
  const std::vector<Slot> slots = AllSlots(f);
  RelaxStats stats;
  absl::StatusOr<Edit> edit = RelaxPoints(f.view(), slots, RelaxOptions{}, nullptr, &stats);
  ASSERT_TRUE(edit.ok()) << edit.status();
  double overshoot = 0.0;
  for (const Eigen::Vector3f& p : edit->changed.positions) {
    overshoot = std::max({overshoot, std::abs(p.x()) - 1.0, std::abs(p.y()) - 1.0});
  }
  std::printf("open border: overshoot %.3f spacings, %zu steps refused outside\n",
              overshoot / spacing, stats.refused_outside);
  EXPECT_GT(stats.refused_outside, 0u);
  // Half the local spacing of the sparse side (twice the mean spacing there).
  EXPECT_LE(overshoot, 1.0 * spacing);
  const PointSet after = Applied(f.points, *edit);
  const std::vector<PointId> ids = IdsOf(f.points, slots);
  EXPECT_LE(Spacing(after, ids).cv, 0.5 * Spacing(f.points, ids).cv);
}

// Two noisy parallel sheets 4 spacings apart, relaxed together: where a sheet is sparse the MLS
// support reaches the other one. Steps are tangential and a projection that jumps is refused,
// so every particle ends on its own sheet (away from the open border, within the noise).
TEST(RelaxTest, TwoCloseSheetsStaySeparate) {
  const int n = 3000;
  const double spacing = 2.0 / std::sqrt(static_cast<double>(n));
  const double gap = 4.0 * spacing;
  PointSet lower = UnevenPlane(n, 10, 0.15 * spacing, 5);
  const PointSet upper = UnevenPlane(n, 10, 0.15 * spacing, 6);
  const std::size_t lower_count = lower.size();
  for (Slot s = 0; s < upper.slot_count(); ++s) {
    lower.Add(upper.positions()[s] + Eigen::Vector3f(0.0f, 0.0f, static_cast<float>(gap)));
  }
  ViewFixture f(std::move(lower));
  const std::vector<Slot> slots = AllSlots(f);
  RelaxStats stats;
  absl::StatusOr<Edit> edit = RelaxPoints(f.view(), slots, RelaxOptions{}, nullptr, &stats);
  ASSERT_TRUE(edit.ok()) << edit.status();
  const PointSet after = Applied(f.points, *edit);
  double worst = 0.0, worst_border = 0.0;
  for (Slot s = 0; s < f.points.slot_count(); ++s) {
    const double sheet = s < lower_count ? 0.0 : gap;
    const Eigen::Vector3f& q = after.positions()[after.SlotOf(f.points.id(s))];
    const double off = std::abs(q.z() - sheet);
    if (std::max(std::abs(q.x()), std::abs(q.y())) > 1.0 - 3.0 * spacing) {
      worst_border = std::max(worst_border, off);
    } else {
      worst = std::max(worst, off);
    }
  }
  std::printf(
      "two sheets: worst distance from the own sheet %.3f spacings inside, %.3f along "
      "the open border, %zu jumps refused\n",
      worst / spacing, worst_border / spacing, stats.refused_jumps);
  EXPECT_LE(worst, 0.75 * spacing);
  // Along the open border the one-sided fits tilt, but no particle is thrown off.
  EXPECT_LE(worst_border, 2.0 * spacing);
}

TEST(RelaxTest, SplatRadiiFollowTheNewSpacing) {
  const double spacing = 2.0 / std::sqrt(3000.0);
  PointSet set = UnevenPlane(3000, 30, 0.0, 4);
  set.EnableRadii();
  ViewFixture f(std::move(set));
  // Radii at 1.5 x the k = 8 spacing estimate, as `radii scale=1.5` would set them.
  {
    SplatRadiusOptions o;
    o.scale = 1.5f;
    const std::vector<Slot> all = AllSlots(f);
    absl::StatusOr<std::vector<float>> radii = EstimateSplatRadii(f.points, all, o);
    ASSERT_TRUE(radii.ok());
    for (std::size_t i = 0; i < all.size(); ++i) f.points.mutable_radii()[all[i]] = (*radii)[i];
  }
  const std::vector<Slot> slots = BrushSlots(f, Box({0, 0, 0}, {0.5, 0.5, 0.5}));
  absl::StatusOr<Edit> edit = RelaxPoints(f.view(), slots, RelaxOptions{});
  ASSERT_TRUE(edit.ok());
  const PointSet after = Applied(f.points, *edit);
  SplatRadiusOptions o;
  o.scale = 1.5f;
  std::vector<Slot> after_slots;
  for (PointId id : edit->changed.ids) after_slots.push_back(after.SlotOf(id));
  absl::StatusOr<std::vector<float>> expected = EstimateSplatRadii(after, after_slots, o);
  ASSERT_TRUE(expected.ok());
  for (std::size_t i = 0; i < after_slots.size(); ++i) {
    ASSERT_GT(edit->changed.radii[i], 0.0f);
    // The estimate over the relaxed vicinity equals the estimate over the whole relaxed set
    // (the vicinity covers every k = 8 neighbourhood), up to the scale's median rounding.
    EXPECT_NEAR(edit->changed.radii[i], (*expected)[i], 1e-3 * spacing) << i;
  }
}

// --- 3. Edge cases ------------------------------------------------------------------------

TEST(RelaxTest, EmptyScopeAndEmptySet) {
  ViewFixture empty{PointSet{}};
  absl::StatusOr<Edit> edit = RelaxPoints(empty.view(), {}, RelaxOptions{});
  ASSERT_TRUE(edit.ok());
  EXPECT_TRUE(edit->empty());
  ViewFixture f(UnevenPlane(500, 0, 0.0, 5));
  edit = RelaxPoints(f.view(), {}, RelaxOptions{});
  ASSERT_TRUE(edit.ok());
  EXPECT_TRUE(edit->empty());
  // Dead and out-of-range slots are ignored.
  const Slot bogus[] = {static_cast<Slot>(f.points.slot_count() + 3), kNoSlot};
  edit = RelaxPoints(f.view(), bogus, RelaxOptions{});
  ASSERT_TRUE(edit.ok());
  EXPECT_TRUE(edit->empty());
}

TEST(RelaxTest, OnePointAloneAndOnePointAmongFixedNeighbours) {
  PointSet single;
  single.Add({1, 2, 3});
  ViewFixture alone(std::move(single));
  absl::StatusOr<Edit> edit = RelaxPoints(alone.view(), AllSlots(alone), RelaxOptions{});
  ASSERT_TRUE(edit.ok()) << edit.status();
  ASSERT_EQ(edit->changed.size(), 1u);
  EXPECT_EQ(edit->changed.positions[0], Eigen::Vector3f(1, 2, 3));

  // A regular grid with one point pushed towards a neighbour: relaxing that point alone moves
  // it back towards the middle of its (fixed) neighbours.
  PointSet grid;
  Slot moved = kNoSlot;
  for (int i = 0; i < 15; ++i) {
    for (int j = 0; j < 15; ++j) {
      const Slot s = grid.Add(Eigen::Vector3f(0.1f * i, 0.1f * j, 0));
      if (i == 7 && j == 7) moved = s;
    }
  }
  grid.mutable_positions()[moved] = Eigen::Vector3f(0.73f, 0.7f, 0);
  ViewFixture f(std::move(grid));
  const Slot scope[] = {moved};
  RelaxStats stats;
  edit = RelaxPoints(f.view(), scope, RelaxOptions{}, nullptr, &stats);
  ASSERT_TRUE(edit.ok()) << edit.status();
  ASSERT_EQ(edit->changed.size(), 1u);
  EXPECT_EQ(edit->changed.ids[0], f.points.id(moved));
  EXPECT_GT(stats.fixed, 8u);
  EXPECT_LT(std::abs(edit->changed.positions[0].x() - 0.7f), 0.015f);
  EXPECT_NEAR(edit->changed.positions[0].y(), 0.7f, 1e-4f);
  EXPECT_NEAR(edit->changed.positions[0].z(), 0.0f, 1e-5f);
}

TEST(RelaxTest, DuplicatesSeparateAndNonFinitePositionsAreLeftOut) {
  PointSet set = UnevenPlane(1500, 0, 0.0, 6);
  // Three copies of some points, and a NaN position.
  const std::size_t n = set.size();
  for (Slot s = 0; s < n; s += 50) {
    set.Add(set.positions()[s]);
    set.Add(set.positions()[s]);
  }
  const Slot nan_slot = set.Add(Eigen::Vector3f(std::nanf(""), 0, 0));
  ViewFixture f(std::move(set));
  const std::vector<Slot> slots = AllSlots(f);
  RelaxStats stats;
  absl::StatusOr<Edit> edit = RelaxPoints(f.view(), slots, RelaxOptions{}, nullptr, &stats);
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_EQ(stats.skipped, 1u);
  EXPECT_EQ(edit->changed.size(), slots.size() - 1);
  for (PointId id : edit->changed.ids) EXPECT_NE(id, f.points.id(nan_slot));
  for (const Eigen::Vector3f& p : edit->changed.positions) ASSERT_TRUE(p.allFinite());
  const PointSet after = Applied(f.points, *edit);
  std::vector<PointId> moved_ids = edit->changed.ids;
  const SpacingStats s = Spacing(after, moved_ids);
  EXPECT_GT(s.min, 0.2 * stats.radius);
  // Coincident points only: no spacing to derive r from; with r given they separate.
  PointSet twins;
  twins.Add({0, 0, 0});
  twins.Add({0, 0, 0});
  ViewFixture t(std::move(twins));
  edit = RelaxPoints(t.view(), AllSlots(t), RelaxOptions{});
  ASSERT_TRUE(edit.ok());
  ASSERT_EQ(edit->changed.size(), 2u);
  EXPECT_EQ(edit->changed.positions[0], edit->changed.positions[1]);
  RelaxOptions given;
  given.radius = 0.1;
  edit = RelaxPoints(t.view(), AllSlots(t), given);
  ASSERT_TRUE(edit.ok());
  ASSERT_EQ(edit->changed.size(), 2u);
  EXPECT_GT((edit->changed.positions[0] - edit->changed.positions[1]).norm(), 0.05f);
  EXPECT_TRUE(edit->changed.positions[0].allFinite());
}

// --- 4. Invalid options -------------------------------------------------------------------

TEST(RelaxTest, InvalidOptionsAreRejectedNamingTheField) {
  ViewFixture f(UnevenPlane(200, 0, 0.0, 7));
  auto expect_invalid = [&](const RelaxOptions& o, std::string_view field) {
    absl::Status s = Validate(o);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << field;
    EXPECT_NE(std::string(s.message()).find(field), std::string::npos) << s.message();
    EXPECT_EQ(RelaxPoints(f.view(), AllSlots(f), o).status().code(),
              absl::StatusCode::kInvalidArgument);
  };
  RelaxOptions o;
  EXPECT_TRUE(Validate(o).ok());
  o.iterations = 0;
  expect_invalid(o, "iterations");
  o = {};
  o.iterations = RelaxOptions::kMaxIterations + 1;
  expect_invalid(o, "iterations");
  o = {};
  o.radius = -1;
  expect_invalid(o, "radius");
  o = {};
  o.radius = std::numeric_limits<double>::infinity();
  expect_invalid(o, "radius");
  o = {};
  o.radius_factor = 0;
  expect_invalid(o, "radius_factor");
  o = {};
  o.radius_start = 0.9;
  expect_invalid(o, "radius_start");
  o = {};
  o.radius_start = RelaxOptions::kMaxRadiusStart + 0.5;
  expect_invalid(o, "radius_start");
  o = {};
  o.step = 0;
  expect_invalid(o, "step");
  o = {};
  o.step = RelaxOptions::kMaxStep * 2;
  expect_invalid(o, "step");
  o = {};
  o.step = std::nan("");
  expect_invalid(o, "step");
  o = {};
  o.fixed_k = 0;
  expect_invalid(o, "fixed_k");
  o = {};
  o.attribute_k = RelaxOptions::kMaxAttributeK + 1;
  expect_invalid(o, "attribute_k");
  o = {};
  o.threads = -1;
  expect_invalid(o, "threads");
  o = {};
  o.mls.degree = 3;
  expect_invalid(o, "degree");
  // The registry parses the same bounds.
  EXPECT_TRUE(ParseToolStep("relax iterations=5 step=0.2 radius=0.05").ok());
  EXPECT_TRUE(ParseToolStep("relax radius_start=1").ok());
  EXPECT_EQ(ParseToolStep("relax radius_start=4").status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ParseToolStep("relax step=2").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ParseToolStep("relax iterations=-1").status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ParseToolStep("relax spin=1").status().code(), absl::StatusCode::kInvalidArgument);
}

// --- 5. Determinism -----------------------------------------------------------------------

TEST(RelaxTest, OneAndManyThreadsAgreeBitForBit) {
  ViewFixture f(UnevenPlane(3000, 20, 0.01, 8));
  const std::vector<Slot> slots = BrushSlots(f, Box({0, 0, 0}, {0.5, 0.5, 0.5}));
  RelaxOptions o;
  o.threads = 1;
  absl::StatusOr<Edit> a = RelaxPoints(f.view(), slots, o);
  o.threads = 2;
  absl::StatusOr<Edit> b = RelaxPoints(f.view(), slots, o);
  absl::StatusOr<Edit> c = RelaxPoints(f.view(), slots, o);
  ASSERT_TRUE(a.ok() && b.ok() && c.ok());
  EXPECT_EQ(a->changed.ids, b->changed.ids);
  EXPECT_EQ(a->changed.positions, b->changed.positions);
  EXPECT_EQ(a->changed.colors, b->changed.colors);
  EXPECT_EQ(b->changed.positions, c->changed.positions);
}

// --- 6. Cancellation ----------------------------------------------------------------------

TEST(RelaxTest, PreCancelledAndMidRunCancellationYieldCancelled) {
  ViewFixture f(UnevenPlane(2000, 10, 0.0, 9));
  const PointSet before = f.points;
  Interrupter cancelled;
  cancelled.Cancel();
  EXPECT_EQ(RelaxPoints(f.view(), AllSlots(f), RelaxOptions{}, &cancelled).status().code(),
            absl::StatusCode::kCancelled);
  Interrupter* self = nullptr;
  double last = 0;
  Interrupter mid([&](std::string_view stage, double fraction) {
    if (stage != "relax") return;  // the MLS projection reports its own stage
    last = fraction;
    if (fraction > 0.3 && self != nullptr) self->Cancel();
  });
  self = &mid;
  EXPECT_EQ(RelaxPoints(f.view(), AllSlots(f), RelaxOptions{}, &mid).status().code(),
            absl::StatusCode::kCancelled);
  EXPECT_LT(last, 0.9);
  EXPECT_TRUE(SamePoints(before, f.points));
}

// --- 7. Invariants ------------------------------------------------------------------------

TEST(RelaxTest, RegistryRunKeepsIdsAndTouchesOnlyTheBrush) {
  SampleScanOptions scan;
  scan.shape = SampleShape::kHeightField;
  scan.points = 5000;
  scan.density_variation = 3.0;
  scan.center = Eigen::Vector3d(500000, 4000000, 100);
  absl::StatusOr<PointSet> terrain = MakeSampleScan(scan);
  ASSERT_TRUE(terrain.ok());
  ViewFixture f(*std::move(terrain));
  const Brush brush = Box(scan.center + Eigen::Vector3d(0.2, 0.1, 0), {0.4, 0.4, 2.0});
  absl::StatusOr<ToolRequest> request =
      ParseToolStep("relax iterations=4 brush=box:500000.2,4000000.1,100,0.4,0.4,2 threads=2");
  ASSERT_TRUE(request.ok()) << request.status();
  absl::StatusOr<Edit> edit = RunTool(*request, f.view());
  ASSERT_TRUE(edit.ok()) << edit.status();
  const std::vector<PointId> inside = testing::OracleIdsInBrush(f.points, brush);
  ASSERT_GT(inside.size(), 100u);
  std::vector<PointId> changed = edit->changed.ids;
  std::sort(changed.begin(), changed.end());
  EXPECT_EQ(changed, inside);
  EXPECT_TRUE(edit->removed.empty());
  EXPECT_TRUE(edit->added.empty());
  EXPECT_EQ(edit->add_columns, 0u);
  EXPECT_EQ(edit->stats.at("moved"), static_cast<double>(inside.size()));
  EXPECT_GT(edit->stats.at("fixed"), 0.0);
  EXPECT_GT(edit->stats.at("radius"), 0.0);
  const PointSet after = Applied(f.points, *edit);
  EXPECT_EQ(after.size(), f.points.size());
  EXPECT_EQ(after.LiveIds().size(), f.points.LiveIds().size());
  const int label = f.points.FindAttribute(kSampleLabelAttribute);
  ASSERT_GE(label, 0);
  for (Slot s = 0; s < f.points.slot_count(); ++s) {
    const PointId id = f.points.id(s);
    const Slot t = after.SlotOf(id);
    ASSERT_NE(t, kNoSlot);
    if (!std::binary_search(inside.begin(), inside.end(), id)) {
      ASSERT_EQ(after.positions()[t], f.points.positions()[s]);
      ASSERT_EQ(after.colors()[t], f.points.colors()[s]);
    } else {
      // The integer label is copied from the nearest original, never blended.
      const double v = after.attribute(label)[t];
      EXPECT_EQ(v, std::round(v));
    }
  }
  // The world position of a relaxed point stays near where it was (local frame precision).
  for (std::size_t i = 0; i < edit->changed.size(); ++i) {
    const Slot s = f.points.SlotOf(edit->changed.ids[i]);
    EXPECT_LT((edit->changed.positions[i] - f.points.positions()[s]).norm(), 0.2f);
  }
}

}  // namespace
}  // namespace scanclean
