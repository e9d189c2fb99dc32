#include "server/tools/fill_holes.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>
#include <string>
#include <vector>

#include "server/core/edit.h"
#include "server/core/kd_index.h"
#include "server/core/splat_radii.h"
#include "server/session/session.h"
#include "tests/tools/tool_test_util.h"

namespace scanclean {
namespace {

using ::testing::HasSubstr;
using testing::ViewFixture;

// World origin of the test scans: far from zero, so that the local frame matters.
const Eigen::Vector3d kOrigin(1000.0, -2000.0, 50.0);

// A hole on the unit sphere: every sample within geodesic radius `radius` of `axis`.
struct Cap {
  Eigen::Vector3d axis;
  double radius;
};

struct Cloud {
  PointSet points;
  std::vector<Eigen::Vector3f> removed;  // the samples cut out (local frame)
  double spacing = 0.0;                  // sqrt(area / samples before cutting)
};

// n samples uniform on the unit sphere (local frame around kOrigin), with exact outward
// normals when asked, colours by height, and the caps cut out.
Cloud Sphere(int n, const std::vector<Cap>& caps, bool normals, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> gauss(0.0, 1.0);
  Cloud c;
  c.points = PointSet(kOrigin);
  c.points.EnableColors();
  if (normals) c.points.EnableNormals();
  c.spacing = std::sqrt(4.0 * std::numbers::pi / n);
  for (int i = 0; i < n; ++i) {
    Eigen::Vector3d d(gauss(rng), gauss(rng), gauss(rng));
    d.normalize();
    bool cut = false;
    for (const Cap& cap : caps) {
      if (std::acos(std::clamp(d.dot(cap.axis.normalized()), -1.0, 1.0)) < cap.radius) cut = true;
    }
    if (cut) {
      c.removed.push_back(d.cast<float>());
      continue;
    }
    const Slot s = c.points.Add(d.cast<float>());
    c.points.mutable_colors()[s] = Rgba{static_cast<std::uint8_t>(128 + 100 * d.z()), 60, 200, 255};
    if (normals) c.points.mutable_normals()[s] = d.cast<float>();
  }
  return c;
}

FillHolesOptions Options(int threads = 1) {
  FillHolesOptions o;
  o.threads = threads;
  return o;
}

absl::StatusOr<Edit> Fill(const ViewFixture& f, const FillHolesOptions& options,
                          FillHolesReport* report = nullptr, ToolScope scope = {}) {
  return FillHolesByDiffusion(f.view(), scope, options, nullptr, report);
}

struct Quality {
  double coverage = 0.0;  // removed samples with a new point within 1.5 spacings
  double mean = 0.0;      // new points' distance to the sphere, in spacings
  double p95 = 0.0;
  double max = 0.0;
  double away = 0.0;  // share of new points more than 2 spacings from every removed sample
};

Quality Measure(const Cloud& c, const Edit& edit) {
  Quality q;
  const std::vector<Eigen::Vector3f>& fresh = edit.added.positions;
  if (fresh.empty()) return q;
  KdIndex fresh_index, removed_index;
  EXPECT_TRUE(fresh_index.Build(fresh).ok());
  EXPECT_TRUE(removed_index.Build(c.removed).ok());
  std::vector<Neighbor> nn;
  const double a = c.spacing;
  std::size_t covered = 0;
  for (const Eigen::Vector3f& r : c.removed) {
    fresh_index.Knn(r, 1, &nn);
    if (!nn.empty() && std::sqrt(nn[0].dist2) <= 1.5 * a) ++covered;
  }
  q.coverage = c.removed.empty() ? 1.0 : static_cast<double>(covered) / c.removed.size();
  std::vector<double> d;
  std::size_t away = 0;
  for (const Eigen::Vector3f& p : fresh) {
    d.push_back(std::abs(p.cast<double>().norm() - 1.0) / a);
    removed_index.Knn(p, 1, &nn);
    if (nn.empty() || std::sqrt(nn[0].dist2) > 2.0 * a) ++away;
  }
  std::sort(d.begin(), d.end());
  double sum = 0.0;
  for (double x : d) sum += x;
  q.mean = sum / d.size();
  q.p95 = d[static_cast<std::size_t>(0.95 * (d.size() - 1))];
  q.max = d.back();
  q.away = static_cast<double>(away) / fresh.size();
  return q;
}

void Print(const char* what, const Quality& q, const FillHolesReport& r, std::size_t added) {
  std::printf(
      "%s: %zu added, coverage %.4f, distance mean %.3f p95 %.3f max %.3f spacings, away %.4f; "
      "rims %zu holes %zu filled %zu voxels %zu unknown %zu iterations %d\n",
      what, added, q.coverage, q.mean, q.p95, q.max, q.away, r.rims, r.holes, r.filled, r.voxels,
      r.unknown, r.iterations);
}

// --- 1. Analytic references -----------------------------------------------------------------

TEST(FillHolesTest, ClosesCapsOnASphere) {
  // 20000 samples (spacing 0.025): caps of 6 and 12 spacings radius (12 and 24 across).
  const std::vector<Cap> caps = {{Eigen::Vector3d(0, 0, 1), 6 * 0.0251},
                                 {Eigen::Vector3d(1, 0.3, -0.2), 12 * 0.0251}};
  for (bool normals : {true, false}) {
    const Cloud c = Sphere(20000, caps, normals, 7);
    ViewFixture f(c.points);
    FillHolesReport report;
    absl::StatusOr<Edit> edit = Fill(f, Options(), &report);
    ASSERT_TRUE(edit.ok()) << edit.status();
    const Quality q = Measure(c, *edit);
    Print(normals ? "sphere, normals" : "sphere, no normals", q, report, edit->added.size());
    EXPECT_EQ(report.filled, 2u);
    EXPECT_GE(q.coverage, 0.97);
    EXPECT_LT(q.mean, 0.25);
    EXPECT_LT(q.max, 1.0);
    EXPECT_LT(q.away, 0.01);
    EXPECT_TRUE(edit->removed.empty());
    EXPECT_TRUE(edit->changed.empty());
  }
}

TEST(FillHolesTest, FillsADiscInANoisyPlaneWithEitherExtraction) {
  // The plane z = 0 over [-1, 1]^2, 40000 uniform samples (spacing 0.01), noise 0.1 spacings,
  // a disc hole of radius 10 spacings at (0.2, -0.1).
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::normal_distribution<double> gauss(0.0, 1.0);
  const double a = 0.01, hole = 10 * a;
  PointSet set(kOrigin);
  set.EnableColors();
  std::vector<Eigen::Vector3f> removed;
  for (int i = 0; i < 40000; ++i) {
    const double x = u(rng), y = u(rng), z = 0.1 * a * gauss(rng);
    if (std::hypot(x - 0.2, y + 0.1) < hole) {
      removed.emplace_back(x, y, 0.0f);
      continue;
    }
    const Slot slot = set.Add(Eigen::Vector3f(x, y, z));
    set.mutable_colors()[slot] = Rgba{static_cast<std::uint8_t>(100 + 100 * x), 80, 40, 255};
  }
  ViewFixture f(std::move(set));
  for (FillExtraction extract : {FillExtraction::kParticles, FillExtraction::kMesh}) {
    FillHolesOptions o = Options();
    o.extract = extract;
    FillHolesReport report;
    absl::StatusOr<Edit> edit = Fill(f, o, &report);
    ASSERT_TRUE(edit.ok()) << edit.status();
    const std::vector<Eigen::Vector3f>& fresh = edit->added.positions;
    KdIndex index;
    ASSERT_TRUE(index.Build(fresh).ok());
    std::vector<Neighbor> nn;
    std::size_t covered = 0;
    for (const Eigen::Vector3f& r : removed) {
      index.Knn(r, 1, &nn);
      if (!nn.empty() && std::sqrt(nn[0].dist2) <= 1.5 * a) ++covered;
    }
    double worst = 0.0, outside = 0.0;
    for (const Eigen::Vector3f& p : fresh) {
      worst = std::max(worst, std::abs(static_cast<double>(p.z())));
      if (std::hypot(p.x() - 0.2, p.y() + 0.1) > hole + 2 * a) outside += 1.0;
    }
    const double coverage = static_cast<double>(covered) / removed.size();
    std::printf(
        "plane, %s: %zu added for %zu removed, coverage %.4f, max |z| %.3f spacings, "
        "outside %.4f\n",
        std::string(FillExtractionName(extract)).c_str(), fresh.size(), removed.size(), coverage,
        worst / a, outside / fresh.size());
    EXPECT_EQ(report.filled, 1u);
    EXPECT_GE(coverage, 0.97);
    EXPECT_LT(worst, 0.5 * a);
    EXPECT_LT(outside / fresh.size(), 0.02);
    EXPECT_GT(fresh.size(), removed.size() / 2);
    EXPECT_LT(fresh.size(), removed.size() * 3 / 2);
    // Colours are blended from the nearest originals (the rim): red grows with x.
    ASSERT_EQ(edit->added.colors.size(), fresh.size());
    for (std::size_t i = 0; i < fresh.size(); ++i) {
      EXPECT_NEAR(edit->added.colors[i].r, 100 + 100 * fresh[i].x(), 12.0);
    }
  }
}

// --- 2. Properties ---------------------------------------------------------------------------

TEST(FillHolesTest, CompleteSurfaceGetsNothing) {
  const Cloud c = Sphere(12000, {}, true, 8);
  ViewFixture f(c.points);
  FillHolesReport report;
  absl::StatusOr<Edit> edit = Fill(f, Options(), &report);
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_EQ(report.holes, 0u);
  EXPECT_TRUE(edit->empty());
}

TEST(FillHolesTest, NewPointsOnlyWhereMissingAndASecondPassAddsLittle) {
  const Cloud c = Sphere(12000, {{Eigen::Vector3d(0, 1, 0), 0.3}}, true, 9);
  ViewFixture f(c.points);
  FillHolesOptions o = Options();
  absl::StatusOr<Edit> first = Fill(f, o);
  ASSERT_TRUE(first.ok()) << first.status();
  ASSERT_GT(first->added.size(), 50u);
  KdIndex originals;
  ASSERT_TRUE(originals.Build(f.points).ok());
  std::vector<Neighbor> nn;
  const float gap = static_cast<float>(o.gap * c.spacing * 0.9);
  for (const Eigen::Vector3f& p : first->added.positions) {
    originals.Knn(p, 1, &nn);
    EXPECT_GE(std::sqrt(nn[0].dist2), gap);
  }
  absl::StatusOr<Delta> delta = MakeDelta(f.points, *first);
  ASSERT_TRUE(delta.ok());
  ASSERT_TRUE(ApplyDelta(*delta, &f.points).ok());
  f.grid.Build(f.points);
  FillHolesReport again;
  absl::StatusOr<Edit> second = Fill(f, o, &again);
  ASSERT_TRUE(second.ok()) << second.status();
  EXPECT_LT(second->added.size(), first->added.size() / 20 + 2) << again.holes;
}

TEST(FillHolesTest, HolesAboveTheSizeLimitStay) {
  // Caps 12 and 40 spacings across; max_size 20 fills the first only.
  const double a = std::sqrt(4 * std::numbers::pi / 12000);
  const Cloud c = Sphere(
      12000, {{Eigen::Vector3d(0, 0, 1), 6 * a}, {Eigen::Vector3d(0, 0, -1), 20 * a}}, true, 10);
  ViewFixture f(c.points);
  FillHolesOptions o = Options();
  o.max_size = 20;
  FillHolesReport report;
  absl::StatusOr<Edit> edit = Fill(f, o, &report);
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_EQ(report.holes, 2u);
  EXPECT_EQ(report.too_large, 1u);
  EXPECT_EQ(report.filled, 1u);
  ASSERT_FALSE(edit->added.empty());
  for (const Eigen::Vector3f& p : edit->added.positions) EXPECT_GT(p.z(), 0.9f);
  // The defaults close both.
  FillHolesReport defaults;
  ASSERT_TRUE(Fill(f, Options(), &defaults).ok());
  EXPECT_EQ(defaults.filled, 2u);
}

TEST(FillHolesTest, AnOpenBorderIsNotAHole) {
  // A hemisphere (z > 0) with a cap hole at the pole: the pole is filled, the open equator is
  // left alone.
  const Cloud full = Sphere(16000, {{Eigen::Vector3d(0, 0, 1), 0.3}}, true, 11);
  PointSet half(kOrigin);
  half.EnableNormals();
  for (Slot s = 0; s < full.points.slot_count(); ++s) {
    const Eigen::Vector3f& p = full.points.positions()[s];
    if (p.z() <= 0.0f) continue;
    const Slot t = half.Add(p);
    half.mutable_normals()[t] = full.points.normals()[s];
  }
  ViewFixture f(std::move(half));
  FillHolesReport report;
  absl::StatusOr<Edit> edit = Fill(f, Options(), &report);
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_EQ(report.filled, 1u);
  ASSERT_FALSE(edit->added.empty());
  for (const Eigen::Vector3f& p : edit->added.positions) EXPECT_GT(p.z(), 0.9f);
}

// --- 3. Edge cases ---------------------------------------------------------------------------

TEST(FillHolesTest, EdgeCases) {
  {
    ViewFixture f{PointSet(kOrigin)};
    absl::StatusOr<Edit> edit = Fill(f, Options());
    ASSERT_TRUE(edit.ok());
    EXPECT_TRUE(edit->empty());
  }
  {
    PointSet one(kOrigin);
    one.Add(Eigen::Vector3f(1, 2, 3));
    ViewFixture f(std::move(one));
    absl::StatusOr<Edit> edit = Fill(f, Options());
    ASSERT_TRUE(edit.ok());
    EXPECT_TRUE(edit->empty());
  }
  {
    PointSet same(kOrigin);
    for (int i = 0; i < 50; ++i) same.Add(Eigen::Vector3f(0.5f, 0.5f, 0.5f));
    ViewFixture f(std::move(same), 1.0f);
    absl::StatusOr<Edit> edit = Fill(f, Options());
    ASSERT_TRUE(edit.ok());
    EXPECT_TRUE(edit->empty());
  }
  {
    // A holed sphere with NaN positions and duplicates mixed in: filled as without them.
    Cloud c = Sphere(12000, {{Eigen::Vector3d(1, 0, 0), 0.3}}, true, 12);
    ViewFixture clean(c.points);
    absl::StatusOr<Edit> reference = Fill(clean, Options());
    ASSERT_TRUE(reference.ok());
    for (int i = 0; i < 20; ++i) {
      const Slot s = c.points.Add(Eigen::Vector3f(NAN, 0.0f, 0.0f));
      c.points.mutable_normals()[s] = Eigen::Vector3f(0, 0, 1);
    }
    ViewFixture dirty(c.points);
    absl::StatusOr<Edit> edit = Fill(dirty, Options());
    ASSERT_TRUE(edit.ok()) << edit.status();
    EXPECT_EQ(edit->added.positions, reference->added.positions);
    for (const Eigen::Vector3f& p : edit->added.positions) EXPECT_TRUE(p.allFinite());
  }
  {
    // A tiny cloud (fewer samples than the MLS and normal neighbourhoods).
    const Cloud c = Sphere(40, {{Eigen::Vector3d(0, 0, 1), 0.5}}, false, 13);
    ViewFixture f(c.points);
    absl::StatusOr<Edit> edit = Fill(f, Options());
    ASSERT_TRUE(edit.ok()) << edit.status();
    for (const Eigen::Vector3f& p : edit->added.positions) EXPECT_TRUE(p.allFinite());
  }
}

// --- 4. Invalid options ----------------------------------------------------------------------

TEST(FillHolesTest, InvalidOptionsNameTheField) {
  const Cloud c = Sphere(2000, {}, true, 14);
  ViewFixture f(c.points);
  struct Case {
    void (*set)(FillHolesOptions*);
    const char* field;
  };
  const Case cases[] = {
      {[](FillHolesOptions* o) { o->max_size = 0; }, "max_size"},
      {[](FillHolesOptions* o) { o->voxel = -1; }, "voxel"},
      {[](FillHolesOptions* o) { o->voxel_scale = 100; }, "voxel_scale"},
      {[](FillHolesOptions* o) { o->band = 0.5; }, "band"},
      {[](FillHolesOptions* o) { o->iterations = -1; }, "iterations"},
      {[](FillHolesOptions* o) { o->gap = 0; }, "gap"},
      {[](FillHolesOptions* o) { o->normal_k = 1; }, "normal_k"},
      {[](FillHolesOptions* o) { o->attribute_k = 0; }, "attribute_k"},
      {[](FillHolesOptions* o) { o->memory_mib = 0; }, "memory_mib"},
      {[](FillHolesOptions* o) { o->threads = -2; }, "threads"},
      {[](FillHolesOptions* o) { o->diffusion.tolerance = 2; }, "diffusion_tolerance"},
      {[](FillHolesOptions* o) { o->mls.degree = 3; }, "mls.degree"},
  };
  for (const Case& k : cases) {
    FillHolesOptions o = Options();
    k.set(&o);
    const absl::Status s = Validate(o);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << k.field;
    EXPECT_THAT(std::string(s.message()), HasSubstr(k.field));
    EXPECT_EQ(Fill(f, o).status().code(), absl::StatusCode::kInvalidArgument) << k.field;
  }
  EXPECT_TRUE(Validate(Options()).ok());
  ToolScope bad;
  bad.kind = ToolScope::Kind::kBrush;
  bad.brush.half_extents = Eigen::Vector3d(-1, 1, 1);
  EXPECT_EQ(Fill(f, Options(), nullptr, bad).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(FillHolesTest, MemoryBoundNamesTheNeedAndTheBound) {
  const Cloud c = Sphere(20000, {{Eigen::Vector3d(0, 0, 1), 0.3}}, true, 15);
  ViewFixture f(c.points);
  FillHolesOptions o = Options();
  o.memory_mib = 1;
  FillHolesReport report;
  const absl::Status s = Fill(f, o, &report).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(std::string(s.message()), HasSubstr("bound of 1 MiB"));
  EXPECT_THAT(std::string(s.message()), HasSubstr("memory_mib"));
  EXPECT_GT(report.memory_bytes, std::size_t{1} << 20);
  // A tiny voxel makes the distance volume the larger need.
  o = Options();
  o.voxel = 1e-4;
  o.memory_mib = 64;
  const absl::Status volume = Fill(f, o).status();
  EXPECT_EQ(volume.code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(std::string(volume.message()), HasSubstr("distance volume"));
}

// --- 5. Determinism --------------------------------------------------------------------------

TEST(FillHolesTest, SameResultForAnyThreadCountAndRun) {
  const Cloud c = Sphere(12000, {{Eigen::Vector3d(0.3, -1, 0.2), 0.25}}, false, 16);
  ViewFixture f(c.points);
  absl::StatusOr<Edit> one = Fill(f, Options(1));
  absl::StatusOr<Edit> again = Fill(f, Options(1));
  absl::StatusOr<Edit> two = Fill(f, Options(2));
  absl::StatusOr<Edit> three = Fill(f, Options(3));
  ASSERT_TRUE(one.ok() && again.ok() && two.ok() && three.ok());
  ASSERT_GT(one->added.size(), 20u);
  for (const Edit* e : {&*again, &*two, &*three}) {
    EXPECT_EQ(e->added.positions, one->added.positions);
    EXPECT_EQ(e->added.colors, one->added.colors);
    EXPECT_EQ(e->stats, one->stats);
  }
}

// --- 6. Cancellation -------------------------------------------------------------------------

TEST(FillHolesTest, PreCancelledChangesNothing) {
  const Cloud c = Sphere(4000, {{Eigen::Vector3d(0, 0, 1), 0.4}}, true, 17);
  ViewFixture f(c.points);
  Interrupter interrupter;
  interrupter.Cancel();
  EXPECT_EQ(FillHolesByDiffusion(f.view(), {}, Options(), &interrupter).status().code(),
            absl::StatusCode::kCancelled);
}

TEST(FillHolesTest, CancellingAtAnyMomentLeavesTheSessionAsItWas) {
  // Counts the progress reports of a full run, then cancels at each of them in turn through a
  // session, and compares the session bit for bit with its state before.
  const Cloud c =
      Sphere(6000, {{Eigen::Vector3d(0, 0, 1), 0.4}, {Eigen::Vector3d(1, 0, 0), 0.3}}, true, 18);
  std::unique_ptr<Session> session = Session::Create("s", "sphere", c.points);
  const auto [before, version] = session->Snapshot(Session::SnapshotOrder::kSlots);
  auto run = [&](Interrupter* interrupter) {
    return session->ApplyTool("fill-holes", "test", [&](const SessionView& view) {
      return FillHolesByDiffusion(view, {}, Options(2), interrupter);
    });
  };
  std::atomic<int> reports{0};
  {
    // A dry run on a copy counts the reports.
    ViewFixture f(c.points);
    Interrupter counting([&](std::string_view, double) { ++reports; });
    ASSERT_TRUE(FillHolesByDiffusion(f.view(), {}, Options(2), &counting).ok());
  }
  ASSERT_GT(reports.load(), 5);
  for (int k = 1; k <= reports.load(); ++k) {
    std::atomic<int> seen{0};
    Interrupter* self = nullptr;
    Interrupter interrupter([&](std::string_view, double) {
      if (++seen == k) self->Cancel();
    });
    self = &interrupter;
    absl::StatusOr<ApplyResult> r = run(&interrupter);
    EXPECT_EQ(r.status().code(), absl::StatusCode::kCancelled) << "cancelled at report " << k;
    const auto [after, after_version] = session->Snapshot(Session::SnapshotOrder::kSlots);
    EXPECT_EQ(after_version, version);
    EXPECT_TRUE(SamePoints(after, before)) << k;
    EXPECT_EQ(session->Summary().undo_depth, 0u);
  }
  // And uncancelled it commits one edit of added points.
  absl::StatusOr<ApplyResult> done = run(nullptr);
  ASSERT_TRUE(done.ok()) << done.status();
  EXPECT_EQ(done->version, version + 1);
  EXPECT_GT(done->added, 0u);
  EXPECT_EQ(done->removed + done->changed, 0u);
}

// --- 7. Invariants ---------------------------------------------------------------------------

TEST(FillHolesTest, BrushConfinesTheFill) {
  // Two caps; a brush over one of them fills only that one, and only inside the brush.
  const Cloud c =
      Sphere(12000, {{Eigen::Vector3d(0, 0, 1), 0.3}, {Eigen::Vector3d(0, 0, -1), 0.3}}, true, 19);
  ViewFixture f(c.points);
  ToolScope scope;
  scope.kind = ToolScope::Kind::kBrush;
  scope.brush.shape = BrushShape::kBox;
  scope.brush.center = kOrigin + Eigen::Vector3d(0.1, 0.0, 1.0);
  scope.brush.half_extents = Eigen::Vector3d(0.2, 0.4, 0.3);
  FillHolesReport report;
  absl::StatusOr<Edit> edit = Fill(f, Options(), &report, scope);
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_EQ(report.filled, 1u);
  EXPECT_EQ(report.outside, 1u);
  ASSERT_GT(edit->added.size(), 20u);
  const BrushVolume volume(scope.brush, kOrigin);
  for (const Eigen::Vector3f& p : edit->added.positions) EXPECT_TRUE(volume.Contains(p));
  EXPECT_TRUE(edit->removed.empty());
  EXPECT_TRUE(edit->changed.empty());
  EXPECT_EQ(edit->add_columns, 0u);
}

TEST(FillHolesTest, SelectionPicksTheHolesWithASelectedRim) {
  const Cloud c =
      Sphere(12000, {{Eigen::Vector3d(0, 0, 1), 0.3}, {Eigen::Vector3d(0, 0, -1), 0.3}}, true, 20);
  ViewFixture f(c.points);
  std::vector<PointId> selected;
  for (Slot s = 0; s < f.points.slot_count(); ++s) {
    if (f.points.positions()[s].z() < -0.8f) selected.push_back(f.points.id(s));
  }
  f.selection = Selection(selected);
  ToolScope scope;
  scope.kind = ToolScope::Kind::kSelection;
  FillHolesReport report;
  absl::StatusOr<Edit> edit = Fill(f, Options(), &report, scope);
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_EQ(report.filled, 1u);
  ASSERT_GT(edit->added.size(), 20u);
  for (const Eigen::Vector3f& p : edit->added.positions) EXPECT_LT(p.z(), -0.9f);
}

TEST(FillHolesTest, NewPointsCarryTheSchemaNormalsAndRadii) {
  Cloud c = Sphere(12000, {{Eigen::Vector3d(0, 0, 1), 0.3}}, true, 21);
  std::vector<Slot> all;
  for (Slot s = 0; s < c.points.slot_count(); ++s) all.push_back(s);
  absl::StatusOr<std::vector<float>> radii = EstimateSplatRadii(c.points, all, {});
  ASSERT_TRUE(radii.ok());
  c.points.EnableRadii();
  for (Slot s : all) c.points.mutable_radii()[s] = 2.0f * (*radii)[s];
  int label = -1;
  ASSERT_TRUE(c.points.AddAttribute({"label", ScalarType::kUInt8}, &label).ok());
  for (Slot s : all) c.points.mutable_attribute(label)[s] = 7;
  ViewFixture f(c.points);
  absl::StatusOr<Edit> edit = Fill(f, Options());
  ASSERT_TRUE(edit.ok()) << edit.status();
  const PointBatch& b = edit->added;
  ASSERT_GT(b.size(), 20u);
  ASSERT_EQ(b.normals.size(), b.size());
  ASSERT_EQ(b.radii.size(), b.size());
  ASSERT_EQ(b.attributes.size(), 1u);
  double radius_sum = 0.0;
  for (std::size_t i = 0; i < b.size(); ++i) {
    // The field's gradient points outwards, like the sample normals.
    EXPECT_GT(b.normals[i].dot(b.positions[i].normalized()), 0.95f);
    EXPECT_NEAR(b.normals[i].norm(), 1.0f, 1e-4f);
    radius_sum += b.radii[i];
    EXPECT_EQ(b.attributes[0][i], 7.0);
  }
  // Radii follow the originals' scale (twice their spacing estimate).
  const double mean_radius = radius_sum / b.size();
  EXPECT_GT(mean_radius, 1.5 * c.spacing);
  EXPECT_LT(mean_radius, 4.0 * c.spacing);
  absl::StatusOr<Delta> delta = MakeDelta(f.points, *edit);
  EXPECT_TRUE(delta.ok()) << delta.status();
}

TEST(FillHolesTest, PreviewShowsTheBandAndTheDiffusedHole) {
  const Cloud c = Sphere(12000, {{Eigen::Vector3d(0, 0, 1), 0.3}}, true, 22);
  ViewFixture f(c.points);
  absl::StatusOr<FillHolesPreview> preview = PreviewFillHoles(f.view(), {}, Options());
  ASSERT_TRUE(preview.ok()) << preview.status();
  ASSERT_EQ(preview->groups.size(), 1u);
  const FillHolesPreview::Group& g = preview->groups[0];
  ASSERT_EQ(g.band.values.size(), g.diffused.values.size());
  ASSERT_GT(g.band.values.size(), 100u);
  EXPECT_NE(g.band.axis, 2);  // the hole's normal is z: the slice contains it
  std::size_t known = 0, unknown = 0, changed = 0;
  for (std::size_t i = 0; i < g.band.values.size(); ++i) {
    EXPECT_EQ(g.band.state[i], g.diffused.state[i]);
    if (g.band.state[i] == 1) {
      ++known;
      EXPECT_EQ(g.band.values[i], g.diffused.values[i]);  // known voxels stay fixed
    }
    if (g.band.state[i] == 2) {
      ++unknown;
      if (g.diffused.values[i] != 0.0f) ++changed;
    }
  }
  EXPECT_GT(known, 20u);
  EXPECT_GT(unknown, 20u);
  EXPECT_GT(changed, unknown / 2);
}

}  // namespace
}  // namespace scanclean
