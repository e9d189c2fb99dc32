#include "server/tools/smoother.h"

#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <map>
#include <random>
#include <set>
#include <vector>

#include "gtest/gtest.h"
#include "server/core/interrupter.h"
#include "server/tools/registry.h"
#include "tests/tools/tool_test_util.h"

namespace scanclean {
namespace {

using testing::ViewFixture;
using Vec = Eigen::Vector3f;

std::vector<Slot> AllSlots(const PointSet& set) {
  std::vector<Slot> slots;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) slots.push_back(s);
  }
  return slots;
}

// `n` points of the sphere of radius `r` (Fibonacci lattice), moved radially by Gaussian noise
// of deviation `sigma`, with exact outward normals and a colour per point.
PointSet NoisySphere(int n, float r, float sigma, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> noise(0.0f, sigma);
  PointSet set;
  set.EnableNormals();
  set.EnableColors();
  const double golden = M_PI * (3.0 - std::sqrt(5.0));
  for (int i = 0; i < n; ++i) {
    const double z = 1.0 - (2.0 * i + 1.0) / n;
    const double rho = std::sqrt(1.0 - z * z);
    const Vec dir(static_cast<float>(rho * std::cos(golden * i)),
                  static_cast<float>(rho * std::sin(golden * i)), static_cast<float>(z));
    const Slot s = set.Add((r + noise(rng)) * dir);
    set.mutable_normals()[s] = dir;
    set.mutable_colors()[s] = Rgba{static_cast<std::uint8_t>(i % 256), 7, 9, 255};
  }
  return set;
}

// A jittered grid on z = 0 of (2n+1)^2 points, spacing `s`, height noise `sigma`.
PointSet NoisyPlane(int n, float s, float sigma, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> noise(0.0f, sigma);
  std::uniform_real_distribution<float> jitter(-0.2f * s, 0.2f * s);
  PointSet set;
  for (int i = -n; i <= n; ++i) {
    for (int j = -n; j <= n; ++j)
      set.Add(Vec(i * s + jitter(rng), j * s + jitter(rng), noise(rng)));
  }
  return set;
}

double SphereRms(const PointSet& set, float r) {
  double sum = 0.0;
  for (Slot s : AllSlots(set)) sum += std::pow(set.positions()[s].norm() - r, 2.0);
  return std::sqrt(sum / set.size());
}

double PlaneRms(const PointSet& set) {
  double sum = 0.0;
  for (Slot s : AllSlots(set)) sum += std::pow(set.positions()[s].z(), 2.0);
  return std::sqrt(sum / set.size());
}

// `set` with the Edit applied (changed points only).
PointSet Applied(const PointSet& set, const Edit& edit) {
  absl::StatusOr<Delta> delta = MakeDelta(set, edit);
  EXPECT_TRUE(delta.ok()) << delta.status();
  PointSet out = set;
  if (delta.ok()) {
    EXPECT_TRUE(ApplyDelta(*delta, &out).ok());
  }
  return out;
}

absl::StatusOr<Edit> Smooth(const ViewFixture& f, std::span<const Slot> slots,
                            const SmoothOptions& options, SmoothStats* stats = nullptr) {
  return SmoothMls(f.view(), slots, options, nullptr, stats);
}

// --- 1. Analytic references ----------------------------------------------------------------

TEST(SmootherTest, NoisySphereResidualDropsAndNormalsImprove) {
  constexpr float kRadius = 1.0f;
  constexpr float kSigma = 0.005f * kRadius;
  ViewFixture f(NoisySphere(8000, kRadius, kSigma, 5));
  // Perturb the normals too, so that the blend has something to fix.
  std::mt19937 rng(9);
  std::normal_distribution<float> tilt(0.0f, 0.1f);
  for (Slot s : AllSlots(f.points)) {
    Vec& n = f.points.mutable_normals()[s];
    n = (n + Vec(tilt(rng), tilt(rng), tilt(rng))).normalized();
  }
  const std::vector<Slot> all = AllSlots(f.points);
  SmoothStats stats;
  const absl::StatusOr<Edit> edit = Smooth(f, all, SmoothOptions{}, &stats);
  ASSERT_TRUE(edit.ok()) << edit.status();
  const PointSet after = Applied(f.points, *edit);
  const double before_rms = SphereRms(f.points, kRadius);
  const double after_rms = SphereRms(after, kRadius);
  EXPECT_NEAR(before_rms, kSigma, 0.1 * kSigma);
  EXPECT_LT(after_rms, 0.4 * before_rms) << before_rms << " -> " << after_rms;

  double angle_before = 0.0;
  double angle_after = 0.0;
  for (Slot s : all) {
    const Vec radial = f.points.positions()[s].normalized();
    angle_before += std::acos(std::min(1.0f, f.points.normals()[s].dot(radial)));
    angle_after += std::acos(std::min(1.0f, after.normals()[s].dot(radial)));
    EXPECT_NEAR(after.normals()[s].norm(), 1.0f, 1e-5f);
  }
  EXPECT_LT(angle_after, 0.3 * angle_before);

  EXPECT_EQ(stats.mls.total(), all.size());
  EXPECT_EQ(stats.mls.projected, all.size());
  EXPECT_EQ(stats.moved, all.size());
  EXPECT_EQ(edit->stats.at("projected"), static_cast<double>(all.size()));
  EXPECT_EQ(edit->stats.at("unchanged"), 0.0);
  EXPECT_EQ(edit->stats.at("moved"), static_cast<double>(all.size()));
}

TEST(SmootherTest, NoisyPlaneResidualDrops) {
  ViewFixture f(NoisyPlane(40, 0.0125f, 0.005f, 3));
  for (int degree : {1, 2}) {
    SmoothOptions options;
    options.mls.degree = degree;
    const absl::StatusOr<Edit> edit = Smooth(f, AllSlots(f.points), options);
    ASSERT_TRUE(edit.ok()) << edit.status();
    const double before = PlaneRms(f.points);
    const double after = PlaneRms(Applied(f.points, *edit));
    EXPECT_LT(after, 0.4 * before) << "degree " << degree << ": " << before << " -> " << after;
  }
}

// shrink=1 through the registry is SmoothOptions::mls.shrink; on a noisy plane, where the
// quadratic terms fit only noise, it ends closer to the plane than the paper's fit at the
// paper's adaptive h (the h chosen from the data widens there until the quadratic's variance
// is small either way).
TEST(SmootherTest, ShrinkFromTheRegistryEndsCloserToANoisyPlane) {
  ViewFixture f(NoisyPlane(40, 0.0125f, 0.005f, 3));
  const absl::StatusOr<ToolRequest> request = ParseToolStep("smooth shrink=1 h_scale=2");
  ASSERT_TRUE(request.ok()) << request.status();
  const absl::StatusOr<Edit> registry = RunTool(*request, f.view());
  SmoothOptions paper_options;
  paper_options.mls.h_scale = 2.0;
  SmoothOptions options = paper_options;
  options.mls.shrink = true;
  const absl::StatusOr<Edit> shrunk = Smooth(f, AllSlots(f.points), options);
  const absl::StatusOr<Edit> paper = Smooth(f, AllSlots(f.points), paper_options);
  ASSERT_TRUE(registry.ok()) << registry.status();
  ASSERT_TRUE(shrunk.ok()) << shrunk.status();
  ASSERT_TRUE(paper.ok()) << paper.status();
  EXPECT_EQ(registry->changed.positions, shrunk->changed.positions);
  const double rms_shrunk = PlaneRms(Applied(f.points, *shrunk));
  const double rms_paper = PlaneRms(Applied(f.points, *paper));
  EXPECT_LT(rms_shrunk, 0.85 * rms_paper) << rms_shrunk << " vs " << rms_paper;
}

// --- 2. Properties -------------------------------------------------------------------------

TEST(SmootherTest, AlphaBlendsLinearlyAndNegativeAlphaEnhances) {
  ViewFixture f(NoisySphere(3000, 1.0f, 0.005f, 21));
  const std::vector<Slot> all = AllSlots(f.points);
  auto run = [&](double alpha) {
    SmoothOptions options;
    options.alpha = alpha;
    absl::StatusOr<Edit> edit = Smooth(f, all, options);
    EXPECT_TRUE(edit.ok()) << edit.status();
    return Applied(f.points, *edit);
  };
  // alpha = 0 changes nothing.
  {
    SmoothOptions zero;
    zero.alpha = 0.0;
    const absl::StatusOr<Edit> edit = Smooth(f, all, zero);
    ASSERT_TRUE(edit.ok());
    EXPECT_TRUE(edit->empty());
  }
  const PointSet full = run(1.0);
  const PointSet half = run(0.5);
  const PointSet sharp = run(-0.75);
  for (Slot s : all) {
    const Vec p = f.points.positions()[s];
    const Vec target = full.positions()[s];  // p' itself
    EXPECT_LT((half.positions()[s] - 0.5f * (p + target)).norm(), 1e-6f);
    EXPECT_LT((sharp.positions()[s] - (1.75f * p - 0.75f * target)).norm(), 1e-6f);
  }
  const double before = SphereRms(f.points, 1.0f);
  EXPECT_LT(SphereRms(half, 1.0f), before);
  EXPECT_GT(SphereRms(sharp, 1.0f), 1.3 * before);
}

TEST(SmootherTest, JacobiStyleResultDoesNotDependOnPointOrder) {
  const PointSet original = NoisySphere(2000, 1.0f, 0.005f, 4);
  // The same points inserted in reverse order (other slots, other ids).
  PointSet reversed;
  reversed.EnableNormals();
  for (Slot s = original.slot_count(); s-- > 0;) {
    const Slot t = reversed.Add(original.positions()[s]);
    reversed.mutable_normals()[t] = original.normals()[s];
  }
  ViewFixture a(original);
  ViewFixture b(reversed);
  const absl::StatusOr<Edit> ea = Smooth(a, AllSlots(a.points), SmoothOptions{});
  const absl::StatusOr<Edit> eb = Smooth(b, AllSlots(b.points), SmoothOptions{});
  ASSERT_TRUE(ea.ok());
  ASSERT_TRUE(eb.ok());
  const PointSet pa = Applied(a.points, *ea);
  const PointSet pb = Applied(b.points, *eb);
  const Slot n = static_cast<Slot>(original.slot_count());
  for (Slot s = 0; s < n; ++s) {
    ASSERT_LT((pa.positions()[s] - pb.positions()[n - 1 - s]).norm(), 1e-6f) << s;
  }
}

// Border attenuation: the displacement is s(d / D) times the unattenuated one, d the distance
// to the nearest point outside the scope (brute force), s the smooth step.
TEST(SmootherTest, BorderAttenuationFollowsTheSmoothStep) {
  ViewFixture f(NoisyPlane(30, 0.01f, 0.003f, 8));
  const Eigen::AlignedBox3f box(Vec(-0.15f, -0.15f, -1), Vec(0.15f, 0.15f, 1));
  std::vector<Slot> scope;
  std::vector<Slot> outside;
  for (Slot s : AllSlots(f.points)) {
    (box.contains(f.points.positions()[s]) ? scope : outside).push_back(s);
  }
  constexpr double kBorder = 0.08;
  SmoothOptions plain;
  SmoothOptions attenuated;
  attenuated.border = kBorder;
  SmoothStats stats;
  const absl::StatusOr<Edit> e0 = Smooth(f, scope, plain);
  const absl::StatusOr<Edit> e1 = Smooth(f, scope, attenuated, &stats);
  ASSERT_TRUE(e0.ok());
  ASSERT_TRUE(e1.ok());
  const PointSet p0 = Applied(f.points, *e0);
  const PointSet p1 = Applied(f.points, *e1);
  std::size_t inside_d = 0;
  double shallow = 0.0, deep = 0.0;
  std::size_t shallow_n = 0, deep_n = 0;
  for (Slot s : scope) {
    const Vec p = f.points.positions()[s];
    double d = std::numeric_limits<double>::infinity();
    for (Slot o : outside)
      d = std::min(d, static_cast<double>((f.points.positions()[o] - p).norm()));
    const double t = std::min(1.0, d / kBorder);
    const double expected = t * t * (3.0 - 2.0 * t);
    const Vec full = p0.positions()[s] - p;
    const Vec got = p1.positions()[s] - p;
    EXPECT_LT((got - static_cast<float>(expected) * full).norm(), 1e-6f) << s;
    if (d < kBorder) ++inside_d;
    const double ratio = full.norm() > 1e-6f ? got.norm() / full.norm() : 1.0;
    if (d < 0.2 * kBorder) {
      shallow += ratio;
      ++shallow_n;
    } else if (d > kBorder) {
      deep += ratio;
      ++deep_n;
    }
  }
  EXPECT_EQ(stats.attenuated, inside_d);
  ASSERT_GT(shallow_n, 0u);
  ASSERT_GT(deep_n, 0u);
  EXPECT_LT(shallow / shallow_n, 0.11);  // s(0.2) = 0.104
  EXPECT_NEAR(deep / deep_n, 1.0, 1e-6);
  // With the whole set in scope there is no border.
  const absl::StatusOr<Edit> whole = Smooth(f, AllSlots(f.points), attenuated, &stats);
  ASSERT_TRUE(whole.ok());
  EXPECT_EQ(stats.attenuated, 0u);
}

// --- 3. Edge cases -------------------------------------------------------------------------

TEST(SmootherTest, EdgeCases) {
  // Empty set and empty scope.
  {
    ViewFixture f{PointSet()};
    const absl::StatusOr<Edit> edit = Smooth(f, {}, SmoothOptions{});
    ASSERT_TRUE(edit.ok());
    EXPECT_TRUE(edit->empty());
    EXPECT_EQ(edit->stats.at("moved"), 0.0);
  }
  // One point: too few neighbours, unchanged.
  {
    PointSet one;
    one.Add(Vec(1, 2, 3));
    ViewFixture f(one);
    SmoothStats stats;
    const absl::StatusOr<Edit> edit = Smooth(f, AllSlots(f.points), SmoothOptions{}, &stats);
    ASSERT_TRUE(edit.ok());
    EXPECT_TRUE(edit->empty());
    EXPECT_EQ(stats.mls.unchanged, 1u);
  }
  // k >= n, duplicates and a NaN position: finite results, the NaN point left alone.
  {
    PointSet set = NoisyPlane(3, 0.1f, 0.01f, 1);  // 49 points
    const Slot dup = set.Add(set.positions()[10]);
    const Slot nan = set.Add(Vec(std::numeric_limits<float>::quiet_NaN(), 0, 0));
    ViewFixture f(set);
    SmoothOptions options;
    options.mls.k = 256;
    SmoothStats stats;
    const absl::StatusOr<Edit> edit = Smooth(f, AllSlots(f.points), options, &stats);
    ASSERT_TRUE(edit.ok()) << edit.status();
    EXPECT_EQ(stats.mls.total(), f.points.size());
    EXPECT_GE(stats.mls.unchanged, 1u);
    for (std::size_t i = 0; i < edit->changed.size(); ++i) {
      EXPECT_TRUE(edit->changed.positions[i].allFinite());
      EXPECT_NE(edit->changed.ids[i], f.points.id(nan));
    }
    const PointSet after = Applied(f.points, *edit);
    EXPECT_EQ(after.positions()[dup], after.positions()[10]);  // the same input, the same p'
  }
  // Collinear points: no plane, nothing moves.
  {
    PointSet line;
    for (int i = 0; i < 30; ++i) line.Add(Vec(0.1f * i, 0.05f * i, 0));
    ViewFixture f(line);
    SmoothStats stats;
    const absl::StatusOr<Edit> edit = Smooth(f, AllSlots(f.points), SmoothOptions{}, &stats);
    ASSERT_TRUE(edit.ok());
    EXPECT_TRUE(edit->empty());
    EXPECT_EQ(stats.mls.unchanged, 30u);
  }
}

// --- 4. Invalid options --------------------------------------------------------------------

TEST(SmootherTest, InvalidOptions) {
  ViewFixture f(NoisyPlane(3, 0.1f, 0.01f, 1));
  const std::vector<Slot> all = AllSlots(f.points);
  auto expect_invalid = [&](SmoothOptions o, const char* field) {
    const absl::StatusOr<Edit> edit = Smooth(f, all, o);
    EXPECT_EQ(edit.status().code(), absl::StatusCode::kInvalidArgument) << field;
    EXPECT_NE(edit.status().message().find(field), std::string::npos) << edit.status();
  };
  SmoothOptions o;
  o.alpha = 2.5;
  expect_invalid(o, "alpha");
  o.alpha = -2.01;
  expect_invalid(o, "alpha");
  o.alpha = std::numeric_limits<double>::quiet_NaN();
  expect_invalid(o, "alpha");
  o = {};
  o.border = -0.1;
  expect_invalid(o, "border");
  o = {};
  o.threads = -1;
  expect_invalid(o, "threads");
  o = {};
  o.mls.degree = 3;
  expect_invalid(o, "degree");
  o = {};
  o.mls.h_scale = -1;
  expect_invalid(o, "h_scale");

  // Through the registry.
  for (const char* step :
       {"smooth alpha=3", "smooth alpha=x", "smooth border=-1", "smooth degree=0", "smooth k=2",
        "smooth h=-1", "smooth shrink=2", "smooth shrink=yes", "smooth bogus=1"}) {
    EXPECT_EQ(ParseToolStep(step).status().code(), absl::StatusCode::kInvalidArgument) << step;
  }
  const absl::StatusOr<ToolRequest> ok = ParseToolStep(
      "smooth alpha=-0.5 degree=1 h=0.2 h_scale=3 k=8 border=0.1 threads=2 "
      "shrink=1 brush=box:0,0,0,1,1,1");
  ASSERT_TRUE(ok.ok()) << ok.status();
  EXPECT_EQ(ok->scope.kind, ToolScope::Kind::kBrush);
}

// --- 5. Determinism ------------------------------------------------------------------------

TEST(SmootherTest, DeterministicAcrossThreads) {
  ViewFixture f(NoisySphere(4000, 1.0f, 0.01f, 13));
  const std::vector<Slot> all = AllSlots(f.points);
  SmoothOptions one;
  one.threads = 1;
  one.border = 0.05;
  SmoothOptions four = one;
  four.threads = 4;
  std::vector<Slot> half(all.begin(), all.begin() + all.size() / 2);
  const absl::StatusOr<Edit> a = Smooth(f, half, one);
  const absl::StatusOr<Edit> b = Smooth(f, half, four);
  const absl::StatusOr<Edit> c = Smooth(f, half, four);
  ASSERT_TRUE(a.ok());
  ASSERT_TRUE(b.ok());
  ASSERT_TRUE(c.ok());
  ASSERT_EQ(a->changed.size(), b->changed.size());
  EXPECT_GT(a->changed.size(), 0u);
  EXPECT_EQ(a->changed.ids, b->changed.ids);
  EXPECT_EQ(a->changed.positions, b->changed.positions);
  EXPECT_EQ(a->changed.normals, b->changed.normals);
  EXPECT_EQ(b->changed.positions, c->changed.positions);
  EXPECT_EQ(a->stats, b->stats);
}

// --- 6. Cancellation -----------------------------------------------------------------------

TEST(SmootherTest, CancelledBeforeStart) {
  ViewFixture f(NoisySphere(1000, 1.0f, 0.01f, 2));
  Interrupter cancelled;
  cancelled.Cancel();
  const absl::StatusOr<Edit> edit =
      SmoothMls(f.view(), AllSlots(f.points), SmoothOptions{}, &cancelled);
  EXPECT_EQ(edit.status().code(), absl::StatusCode::kCancelled);
  // Through the registry as well.
  const absl::StatusOr<ToolRequest> request = ParseToolStep("smooth");
  ASSERT_TRUE(request.ok());
  EXPECT_EQ(RunTool(*request, f.view(), &cancelled).status().code(), absl::StatusCode::kCancelled);
}

TEST(SmootherTest, CancelledWhileProjecting) {
  ViewFixture f(NoisySphere(20000, 1.0f, 0.01f, 2));
  // Cancels at the first progress report, i.e. after the first block of projections.
  Interrupter* self = nullptr;
  Interrupter interrupter([&](std::string_view, double) { self->Cancel(); });
  self = &interrupter;
  SmoothOptions options;
  options.threads = 1;
  const absl::StatusOr<Edit> edit = SmoothMls(f.view(), AllSlots(f.points), options, &interrupter);
  EXPECT_EQ(edit.status().code(), absl::StatusCode::kCancelled);
}

// --- 7. Invariants -------------------------------------------------------------------------

TEST(SmootherTest, OnlyScopePointsChangeIdsAndAttributesKept) {
  PointSet set = NoisySphere(4000, 1.0f, 0.01f, 17);
  int attribute = -1;
  ASSERT_TRUE(set.AddAttribute({"intensity", ScalarType::kUInt16}, &attribute).ok());
  for (Slot s : AllSlots(set)) set.mutable_attribute(attribute)[s] = s % 1000;
  // Tombstones in the middle.
  for (PointId id = 0; id < 4000; id += 97) set.Erase(id);
  ViewFixture f(set);
  // Scope: the brush ellipsoid around (0, 0, 1) through the registry.
  const absl::StatusOr<ToolRequest> request =
      ParseToolStep("smooth alpha=0.8 brush=ellipsoid:0,0,1,0.4,0.4,0.3");
  ASSERT_TRUE(request.ok()) << request.status();
  const std::vector<PointId> inside = testing::OracleIdsInBrush(f.points, request->scope.brush);
  ASSERT_GT(inside.size(), 100u);
  const absl::StatusOr<Edit> edit = RunTool(*request, f.view());
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_TRUE(edit->removed.empty());
  EXPECT_TRUE(edit->added.empty());
  EXPECT_EQ(edit->add_columns, 0u);
  EXPECT_EQ(edit->changed.size(), inside.size());
  const std::set<PointId> inside_set(inside.begin(), inside.end());
  for (std::size_t i = 0; i < edit->changed.size(); ++i) {
    const PointId id = edit->changed.ids[i];
    EXPECT_TRUE(inside_set.contains(id)) << id;
    const Slot s = f.points.SlotOf(id);
    ASSERT_NE(s, kNoSlot);
    EXPECT_EQ(edit->changed.colors[i], f.points.colors()[s]);
    EXPECT_EQ(edit->changed.attributes[attribute][i], f.points.attribute(attribute)[s]);
  }
  const PointSet after = Applied(f.points, *edit);
  EXPECT_EQ(after.LiveIds(), f.points.LiveIds());
  for (Slot s : AllSlots(f.points)) {
    if (inside_set.contains(f.points.id(s))) continue;
    EXPECT_EQ(after.positions()[s], f.points.positions()[s]);
    EXPECT_EQ(after.normals()[s], f.points.normals()[s]);
  }
  EXPECT_EQ(edit->stats.at("moved"), static_cast<double>(inside.size()));

  // A set without normals stays without.
  PointSet bare;
  for (Slot s : AllSlots(set)) bare.Add(set.positions()[s]);
  ViewFixture g(bare);
  const absl::StatusOr<Edit> plain = Smooth(g, AllSlots(g.points), SmoothOptions{});
  ASSERT_TRUE(plain.ok());
  EXPECT_FALSE(plain->changed.empty());
  EXPECT_TRUE(plain->changed.normals.empty());
  EXPECT_EQ(plain->add_columns, 0u);
}

}  // namespace
}  // namespace scanclean
