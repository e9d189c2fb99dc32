#include "server/tools/spray.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <numbers>
#include <random>
#include <vector>

#include "server/core/edit.h"
#include "server/core/splat_radii.h"
#include "server/tools/registry.h"
#include "tests/tools/tool_test_util.h"

namespace scanclean {
namespace {

using ::testing::HasSubstr;
using testing::OracleContains;
using testing::ViewFixture;

// World origin of the test scans: far from zero, so that the local frame matters.
const Eigen::Vector3d kOrigin(1000.0, -2000.0, 50.0);

constexpr double kSpacing = 0.01;  // mean sample spacing sqrt(area / n), world units
constexpr double kHole = 5.0 * kSpacing;

// Gives every point a radius from its spacing, as the `radii` tool does.
void AddRadii(PointSet* set) {
  std::vector<Slot> slots;
  for (Slot s = 0; s < set->slot_count(); ++s) {
    if (set->is_live(s)) slots.push_back(s);
  }
  absl::StatusOr<std::vector<float>> radii = EstimateSplatRadii(*set, slots, {});
  ASSERT_TRUE(radii.ok()) << radii.status();
  set->EnableRadii();
  for (std::size_t i = 0; i < slots.size(); ++i) set->mutable_radii()[slots[i]] = (*radii)[i];
}

// The plane z = 0 (world z = kOrigin.z()) over [-half, half]^2 around kOrigin, sampled
// uniformly at random with mean spacing kSpacing, Gaussian noise `sigma` along z, and a disc
// hole of radius `hole` around the centre. Colours vary with x; splat radii when asked.
PointSet NoisyPlane(double half, double sigma, double hole, bool radii, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-half, half);
  std::normal_distribution<double> gauss(0.0, 1.0);
  const int n = static_cast<int>(std::lround(4.0 * half * half / (kSpacing * kSpacing)));
  PointSet set(kOrigin);
  set.EnableColors();
  for (int i = 0; i < n; ++i) {
    const double x = u(rng), y = u(rng), z = sigma * gauss(rng);
    if (x * x + y * y < hole * hole) continue;
    const Slot s = set.Add(Eigen::Vector3f(x, y, z));
    set.mutable_colors()[s] = Rgba{static_cast<std::uint8_t>(128 + 100 * x / half), 50, 200, 255};
  }
  if (radii) AddRadii(&set);
  return set;
}

// A unit sphere around kOrigin with n uniform samples and a cap of geodesic radius `hole`
// around +z removed.
PointSet NoisySphere(int n, double sigma, double hole, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> gauss(0.0, 1.0);
  PointSet set(kOrigin);
  for (int i = 0; i < n; ++i) {
    Eigen::Vector3d d(gauss(rng), gauss(rng), gauss(rng));
    d.normalize();
    const double r = 1.0 + sigma * gauss(rng);
    if (std::acos(std::clamp(d.z(), -1.0, 1.0)) < hole) continue;
    set.Add((r * d).cast<float>());
  }
  AddRadii(&set);
  return set;
}

Brush Ellipsoid(const Eigen::Vector3d& center_local, double rx, double ry, double rz) {
  Brush b;
  b.shape = BrushShape::kEllipsoid;
  b.center = kOrigin + center_local;
  b.half_extents = Eigen::Vector3d(rx, ry, rz);
  return b;
}

// The brush over the plane's hole: 1.4 hole radii wide, 3 spacings thick.
Brush HoleBrush() {
  return Ellipsoid(Eigen::Vector3d::Zero(), 1.4 * kHole, 1.4 * kHole, 3 * kSpacing);
}

SprayOptions Options(int threads = 1) {
  SprayOptions o;
  o.threads = threads;
  return o;
}

absl::StatusOr<Edit> Spray(const ViewFixture& f, const Brush& brush, const SprayOptions& options,
                           SprayReport* report = nullptr) {
  return SprayPoints(f.view(), brush, options, nullptr, report);
}

// Applies `edit` as a session would (fresh ids) and refreshes the grid.
void Apply(ViewFixture* f, const Edit& edit) {
  absl::StatusOr<Delta> delta = MakeDelta(f->points, edit);
  ASSERT_TRUE(delta.ok()) << delta.status();
  ASSERT_TRUE(ApplyDelta(*delta, &f->points).ok());
  f->grid.Build(f->points);
}

// Positions (local) of the live points with ids >= first_new.
std::vector<Eigen::Vector3f> NewPoints(const PointSet& set, PointId first_new) {
  std::vector<Eigen::Vector3f> out;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s) && set.id(s) >= first_new) out.push_back(set.positions()[s]);
  }
  return out;
}

// Share of the hole disc (positions on a grid of pitch spacing / 10) with a point of `pts`
// within `reach` (3D distance). `lift` maps a disc position (x, y) to the true surface.
template <typename Lift>
double HoleCoverage(const std::vector<Eigen::Vector3f>& pts, double radius, double reach,
                    Lift lift) {
  const double pitch = kSpacing / 10;
  const int n = static_cast<int>(std::ceil(radius / pitch));
  int inside = 0, covered = 0;
  for (int i = -n; i <= n; ++i) {
    for (int j = -n; j <= n; ++j) {
      const double x = i * pitch, y = j * pitch;
      if (x * x + y * y > radius * radius) continue;
      ++inside;
      const Eigen::Vector3d q = lift(x, y);
      for (const Eigen::Vector3f& p : pts) {
        if ((p.cast<double>() - q).squaredNorm() <= reach * reach) {
          ++covered;
          break;
        }
      }
    }
  }
  return inside == 0 ? 0.0 : static_cast<double>(covered) / inside;
}

bool SameBatch(const PointBatch& a, const PointBatch& b) {
  return a.positions == b.positions && a.normals == b.normals && a.colors == b.colors &&
         a.radii == b.radii && a.attributes == b.attributes;
}

// --- 1. Analytic references -----------------------------------------------------------------

TEST(SprayTest, FillsADiscHoleInANoisyPlane) {
  const double sigma = 0.05 * kSpacing;
  ViewFixture f(NoisyPlane(25 * kSpacing, sigma, kHole, /*radii=*/true, 3));
  const PointId first_new = f.points.next_id();
  const Brush brush = HoleBrush();
  std::size_t added = 0;
  for (int request = 0; request < 5; ++request) {
    absl::StatusOr<Edit> edit = Spray(f, brush, Options());
    ASSERT_TRUE(edit.ok()) << edit.status();
    added += edit->added.size();
    Apply(&f, *edit);
  }
  const std::vector<Eigen::Vector3f> fresh = NewPoints(f.points, first_new);
  ASSERT_EQ(fresh.size(), added);
  auto on_plane = [](double x, double y) { return Eigen::Vector3d(x, y, 0.0); };
  const double coverage = HoleCoverage(fresh, kHole, 1.5 * kSpacing, on_plane);
  int outside = 0;
  double worst = 0.0;
  for (const Eigen::Vector3f& p : fresh) {
    if (std::hypot(p.x(), p.y()) > kHole + kSpacing) ++outside;
    worst = std::max(worst, std::abs(static_cast<double>(p.z())));
  }
  const double outside_share = static_cast<double>(outside) / std::max<std::size_t>(1, added);
  std::printf(
      "plane: %zu added (hole ~%.0f spacing cells), coverage %.4f, outside %.4f, "
      "max |z| %.3f sigma\n",
      added, std::numbers::pi * 25.0, coverage, outside_share, worst / sigma);
  EXPECT_GE(coverage, 0.95);
  EXPECT_LT(outside_share, 0.02);
  EXPECT_LT(worst, 3.0 * sigma);
  EXPECT_GT(added, 25u);   // a third of the missing ~78 points at least
  EXPECT_LT(added, 160u);  // not piled up
}

TEST(SprayTest, OneRequestReachesTheRimOfAHole) {
  // The band of the hole along its rim (the outer spacing) is where the rim's splats reach in
  // over nothing sampled: one request covers it from the open side without stepping past the
  // rim into the sampled surface.
  for (std::uint64_t seed : {3u, 4u, 5u}) {
    ViewFixture f(NoisyPlane(25 * kSpacing, 0.05 * kSpacing, kHole, /*radii=*/true, seed));
    absl::StatusOr<Edit> edit = Spray(f, HoleBrush(), Options());
    ASSERT_TRUE(edit.ok()) << edit.status();
    const std::vector<Eigen::Vector3f>& fresh = edit->added.positions;
    const double pitch = kSpacing / 10, reach = 1.5 * kSpacing;
    int band = 0, covered = 0;
    for (double x = -kHole; x <= kHole; x += pitch) {
      for (double y = -kHole; y <= kHole; y += pitch) {
        const double rho = std::hypot(x, y);
        if (rho > kHole || rho < kHole - kSpacing) continue;
        ++band;
        for (const Eigen::Vector3f& p : fresh) {
          if (std::hypot(p.x() - x, p.y() - y) <= reach) {
            ++covered;
            break;
          }
        }
      }
    }
    int beyond = 0;
    for (const Eigen::Vector3f& p : fresh) {
      if (std::hypot(p.x(), p.y()) > kHole + 0.5 * kSpacing) ++beyond;
    }
    const double share = static_cast<double>(covered) / band;
    std::printf("rim band, seed %d: %zu added, band coverage %.4f, %d beyond the rim\n",
                static_cast<int>(seed), fresh.size(), share, beyond);
    EXPECT_GE(share, 0.95) << seed;
    EXPECT_LE(beyond, 1) << seed;
  }
}

TEST(SprayTest, HolesFillWithoutSpillingPastTheirRim) {
  // The rim of a randomly sampled hole is ragged: notches a spacing deep open onto the hole,
  // and a candidate in one is as far from the samples as one inside the hole. Over ten holes
  // (a brush 1.5 hole radii wide, sprayed until a request adds nothing), fewer than 2 % of
  // each hole's new points may lie past the cut radius, and every hole is covered.
  int spilling = 0;
  for (std::uint64_t seed = 11; seed < 21; ++seed) {
    ViewFixture f(NoisyPlane(25 * kSpacing, 0.05 * kSpacing, kHole, /*radii=*/true, seed));
    const PointId first_new = f.points.next_id();
    const Brush brush = Ellipsoid(Eigen::Vector3d::Zero(), 1.5 * kHole, 1.5 * kHole, 3 * kSpacing);
    for (int request = 0; request < 6; ++request) {
      absl::StatusOr<Edit> edit = Spray(f, brush, Options());
      ASSERT_TRUE(edit.ok()) << edit.status();
      if (edit->added.empty()) break;
      Apply(&f, *edit);
    }
    const std::vector<Eigen::Vector3f> fresh = NewPoints(f.points, first_new);
    ASSERT_FALSE(fresh.empty());
    int past = 0;
    for (const Eigen::Vector3f& p : fresh) past += std::hypot(p.x(), p.y()) > kHole ? 1 : 0;
    const double share = static_cast<double>(past) / static_cast<double>(fresh.size());
    auto on_plane = [](double x, double y) { return Eigen::Vector3d(x, y, 0.0); };
    const double coverage = HoleCoverage(fresh, kHole, 1.5 * kSpacing, on_plane);
    std::printf("seed %d: %zu added, %d past the rim (%.1f %%), coverage %.3f\n",
                static_cast<int>(seed), fresh.size(), past, 100.0 * share, coverage);
    spilling += share >= 0.02 ? 1 : 0;
    EXPECT_GE(coverage, 0.95) << seed;
  }
  EXPECT_EQ(spilling, 0);
}

TEST(SprayTest, FillsACapHoleInASphere) {
  const double sigma = 0.004;
  const int n = 12000;
  const double spacing = std::sqrt(4 * std::numbers::pi / n);  // ~0.032
  const double hole = 5 * spacing;
  ViewFixture f(NoisySphere(n, sigma, hole, 7));
  const PointId first_new = f.points.next_id();
  const Brush brush = Ellipsoid(Eigen::Vector3d(0, 0, 1), 1.4 * hole, 1.4 * hole, 3 * spacing);
  for (int request = 0; request < 5; ++request) {
    absl::StatusOr<Edit> edit = Spray(f, brush, Options());
    ASSERT_TRUE(edit.ok()) << edit.status();
    Apply(&f, *edit);
  }
  const std::vector<Eigen::Vector3f> fresh = NewPoints(f.points, first_new);
  ASSERT_FALSE(fresh.empty());
  double worst = 0.0;
  int outside = 0;
  for (const Eigen::Vector3f& p : fresh) {
    const Eigen::Vector3d q = p.cast<double>();
    worst = std::max(worst, std::abs(q.norm() - 1.0));
    if (std::acos(std::clamp(q.normalized().z(), -1.0, 1.0)) > hole + spacing) ++outside;
  }
  // Coverage of the cap, sampled over its tangent disc and lifted onto the sphere.
  std::vector<Eigen::Vector3f> scaled;  // HoleCoverage samples at kSpacing / 10: rescale
  const double s = kSpacing / spacing;
  for (const Eigen::Vector3f& p : fresh) scaled.push_back((p.cast<double>() * s).cast<float>());
  auto on_sphere = [&](double x, double y) -> Eigen::Vector3d {
    const double ux = x / s, uy = y / s;
    return Eigen::Vector3d(ux, uy, std::sqrt(std::max(0.0, 1.0 - ux * ux - uy * uy))) * s;
  };
  const double coverage = HoleCoverage(scaled, std::sin(hole) * s, 1.5 * kSpacing, on_sphere);
  std::printf("sphere: %zu added, coverage %.4f, outside %d, max radial error %.3f sigma\n",
              fresh.size(), coverage, outside, worst / sigma);
  EXPECT_GE(coverage, 0.95);
  EXPECT_LT(static_cast<double>(outside) / fresh.size(), 0.02);
  EXPECT_LT(worst, 3.0 * sigma);
}

// Random samples (mean spacing kSpacing, noise `sigma` along z) of the rectangle
// [x0, x1] x [-half, half] at height z, skipping the disc of radius `hole` around the origin.
void AddFace(PointSet* set, double x0, double x1, double half, double z, double sigma, double hole,
             std::mt19937_64* rng) {
  std::uniform_real_distribution<double> ux(x0, x1), uy(-half, half);
  std::normal_distribution<double> gauss(0.0, 1.0);
  const int n = static_cast<int>(std::lround((x1 - x0) * 2.0 * half / (kSpacing * kSpacing)));
  for (int i = 0; i < n; ++i) {
    const double x = ux(*rng), y = uy(*rng);
    if (x * x + y * y < hole * hole) continue;
    set->Add(Eigen::Vector3f(x, y, z + sigma * gauss(*rng)));
  }
}

TEST(SprayTest, AHoleInAThinPlateFillsItsOwnFace) {
  // Two faces 12 spacings apart, the hole in the upper one, a ball brush of 1.5 hole radii
  // reaching 7.5 spacings into the plate. Candidates drawn deep inside the plate see both
  // faces in their support, and the MLS iteration can settle between them; the tool starts
  // them on the plane of the samples in the brush. (With the faces 8 spacings apart the lower
  // one is nearer to the hole's middle than the far rim, and the surface itself sags.)
  const double sigma = 0.05 * kSpacing;
  const double top = 6 * kSpacing;
  PointSet set(kOrigin);
  std::mt19937_64 rng(21);
  AddFace(&set, -25 * kSpacing, 25 * kSpacing, 25 * kSpacing, top, sigma, kHole, &rng);
  AddFace(&set, -25 * kSpacing, 25 * kSpacing, 25 * kSpacing, -top, sigma, 0.0, &rng);
  AddRadii(&set);
  ViewFixture f(std::move(set));
  const PointId first_new = f.points.next_id();
  const Brush brush = Ellipsoid(Eigen::Vector3d(0, 0, top), 1.5 * kHole, 1.5 * kHole, 1.5 * kHole);
  for (int request = 0; request < 3; ++request) {
    absl::StatusOr<Edit> edit = Spray(f, brush, Options());
    ASSERT_TRUE(edit.ok()) << edit.status();
    Apply(&f, *edit);
  }
  const std::vector<Eigen::Vector3f> fresh = NewPoints(f.points, first_new);
  ASSERT_FALSE(fresh.empty());
  double worst = 0.0;
  for (const Eigen::Vector3f& p : fresh) worst = std::max(worst, std::abs(p.z() - top));
  auto on_top = [&](double x, double y) { return Eigen::Vector3d(x, y, top); };
  const double coverage = HoleCoverage(fresh, kHole, 1.5 * kSpacing, on_top);
  std::printf("plate: %zu added, coverage %.4f, max distance to the upper face %.3f spacings\n",
              fresh.size(), coverage, worst / kSpacing);
  EXPECT_GE(coverage, 0.95);
  EXPECT_LT(worst, 0.5 * kSpacing);
}

TEST(SprayTest, AHoleNextToACreaseStaysOnItsFace) {
  // The floor z = 0 with a hole, and a wall x = 8 spacings rising 10 spacings from it: the
  // crease is 3 spacings beyond the hole's rim, outside the brush but inside an MLS support
  // as wide as the hole. The request's h comes from the spacing at the rim.
  const double sigma = 0.05 * kSpacing;
  const double wall = 8 * kSpacing;
  PointSet set(kOrigin);
  std::mt19937_64 rng(23);
  AddFace(&set, -25 * kSpacing, wall, 25 * kSpacing, 0.0, sigma, kHole, &rng);
  {
    std::uniform_real_distribution<double> uy(-25 * kSpacing, 25 * kSpacing), uz(0, 10 * kSpacing);
    std::normal_distribution<double> gauss(0.0, 1.0);
    const int n = static_cast<int>(std::lround(50.0 * 10.0));
    for (int i = 0; i < n; ++i) {
      set.Add(Eigen::Vector3f(wall + sigma * gauss(rng), uy(rng), uz(rng)));
    }
  }
  AddRadii(&set);
  ViewFixture f(std::move(set));
  const PointId first_new = f.points.next_id();
  const Brush brush = Ellipsoid(Eigen::Vector3d::Zero(), 1.5 * kHole, 1.5 * kHole, 1.5 * kHole);
  for (int request = 0; request < 3; ++request) {
    absl::StatusOr<Edit> edit = Spray(f, brush, Options());
    ASSERT_TRUE(edit.ok()) << edit.status();
    Apply(&f, *edit);
  }
  const std::vector<Eigen::Vector3f> fresh = NewPoints(f.points, first_new);
  ASSERT_FALSE(fresh.empty());
  double sum2 = 0.0, worst = 0.0;
  for (const Eigen::Vector3f& p : fresh) {
    sum2 += static_cast<double>(p.z()) * p.z();
    worst = std::max(worst, std::abs(static_cast<double>(p.z())));
  }
  const double rms = std::sqrt(sum2 / fresh.size());
  auto on_floor = [](double x, double y) { return Eigen::Vector3d(x, y, 0.0); };
  const double coverage = HoleCoverage(fresh, kHole, 1.5 * kSpacing, on_floor);
  std::printf("crease: %zu added, coverage %.4f, |z| RMS %.3f, max %.3f spacings\n", fresh.size(),
              coverage, rms / kSpacing, worst / kSpacing);
  EXPECT_GE(coverage, 0.95);
  // The wall's samples still weigh in a little (measured: 0.24 spacings RMS, 0.6 at most).
  EXPECT_LT(rms, 0.35 * kSpacing);
  EXPECT_LT(worst, 1.0 * kSpacing);
}

TEST(SprayTest, OneKernelWidthPerRequestFromTheVicinitySpacing) {
  ViewFixture f(NoisyPlane(25 * kSpacing, 0.05 * kSpacing, kHole, /*radii=*/true, 3));
  SprayReport report;
  ASSERT_TRUE(Spray(f, HoleBrush(), Options(), &report).ok());
  // Over a hole the spacing is the rim's: above the plane's mean spacing, below 2x.
  EXPECT_GT(report.spacing, 1.0 * kSpacing);
  EXPECT_LT(report.spacing, 2.0 * kSpacing);
  EXPECT_FLOAT_EQ(report.h, static_cast<float>(Options().mls.h_scale * report.spacing));
  // A global h given by the caller is used as it is.
  SprayOptions fixed = Options();
  fixed.mls.h = 0.03;
  ASSERT_TRUE(Spray(f, HoleBrush(), fixed, &report).ok());
  EXPECT_FLOAT_EQ(report.h, 0.03f);
}

// --- 2. Properties -------------------------------------------------------------------------

TEST(SprayTest, AFullyCoveredAreaGetsAlmostNothing) {
  ViewFixture f(NoisyPlane(25 * kSpacing, 0.05 * kSpacing, 0.0, /*radii=*/true, 5));
  const Brush brush = HoleBrush();
  const std::size_t inside = testing::OracleIdsInBrush(f.points, brush).size();
  std::size_t added = 0;
  for (int request = 0; request < 3; ++request) {
    SprayReport report;
    absl::StatusOr<Edit> edit = Spray(f, brush, Options(), &report);
    ASSERT_TRUE(edit.ok()) << edit.status();
    EXPECT_EQ(report.added, edit->added.size());
    EXPECT_EQ(report.unprojected + report.outside + report.covered + report.added,
              report.candidates);
    added += edit->added.size();
    Apply(&f, *edit);
  }
  std::printf("covered plane: %zu added over %zu points in the brush\n", added, inside);
  EXPECT_LE(static_cast<double>(added), 0.05 * inside);
}

TEST(SprayTest, ThePaperMeanTestAloneFillsTheGapsOfARandomSampling) {
  // Eq. 8 on its own scatters around 1 on a complete random sampling; the guard is what keeps
  // the default from densifying it (docs/tools/spray.md).
  ViewFixture f(NoisyPlane(25 * kSpacing, 0.05 * kSpacing, 0.0, /*radii=*/true, 5));
  SprayOptions mean = Options();
  mean.test = SprayCoverageTest::kMean;
  mean.seed = 11;
  SprayOptions guarded = Options();
  guarded.seed = 11;
  absl::StatusOr<Edit> a = Spray(f, HoleBrush(), mean);
  absl::StatusOr<Edit> b = Spray(f, HoleBrush(), guarded);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_GT(a->added.size(), 5 * std::max<std::size_t>(1, b->added.size()));
}

TEST(SprayTest, ThePaperMeanTestLeavesARegularSamplingAlone) {
  // On a regular grid r̄/d̄ stays above 1 everywhere (splat_radii.h), so eq. 8 adds nothing.
  PointSet set(kOrigin);
  for (int i = -25; i <= 25; ++i) {
    for (int j = -25; j <= 25; ++j) set.Add(Eigen::Vector3f(i * kSpacing, j * kSpacing, 0));
  }
  AddRadii(&set);
  ViewFixture f(std::move(set));
  SprayOptions mean = Options();
  mean.test = SprayCoverageTest::kMean;
  SprayReport report;
  absl::StatusOr<Edit> edit = Spray(f, HoleBrush(), mean, &report);
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_EQ(edit->added.size(), 0u);
  EXPECT_GT(report.covered, 100u);
}

TEST(SprayTest, OneRequestDoesNotPilePointsOnOneSpot) {
  // 20x the default candidates into the hole: accepted points count as neighbours of later
  // candidates, so the count stays near the number of missing samples (~78), and no two new
  // points come nearer than a quarter of the spacing (the guarded test's gap).
  ViewFixture f(NoisyPlane(25 * kSpacing, 0.05 * kSpacing, kHole, /*radii=*/true, 3));
  for (std::size_t count : {std::size_t{512}, std::size_t{5120}}) {
    SprayOptions o = Options();
    o.count = count;
    SprayReport report;
    absl::StatusOr<Edit> edit = Spray(f, HoleBrush(), o, &report);
    ASSERT_TRUE(edit.ok()) << edit.status();
    EXPECT_GT(edit->added.size(), 30u) << count;
    EXPECT_LT(edit->added.size(), 160u) << count;
    const std::vector<Eigen::Vector3f>& added = edit->added.positions;
    double nearest = std::numeric_limits<double>::infinity();
    for (std::size_t a = 0; a < added.size(); ++a) {
      for (std::size_t b = a + 1; b < added.size(); ++b) {
        nearest = std::min(nearest, static_cast<double>((added[a] - added[b]).norm()));
      }
    }
    EXPECT_GT(nearest, 0.25 * report.spacing) << count << ": spacing " << report.spacing;
  }
}

TEST(SprayTest, NewPointsCarryMlsNormalsInterpolatedColoursAndSpacingRadii) {
  PointSet set = NoisyPlane(25 * kSpacing, 0.05 * kSpacing, kHole, /*radii=*/true, 3);
  set.EnableNormals();
  for (Slot s = 0; s < set.slot_count(); ++s) set.mutable_normals()[s] = Eigen::Vector3f(0, 0, -1);
  ViewFixture f(std::move(set));
  absl::StatusOr<Edit> edit = Spray(f, HoleBrush(), Options());
  ASSERT_TRUE(edit.ok()) << edit.status();
  const PointBatch& added = edit->added;
  ASSERT_GT(added.size(), 10u);
  ASSERT_EQ(added.normals.size(), added.size());
  ASSERT_EQ(added.colors.size(), added.size());
  ASSERT_EQ(added.radii.size(), added.size());
  for (std::size_t i = 0; i < added.size(); ++i) {
    // Oriented like the sample normals (-z), unit length.
    EXPECT_NEAR(added.normals[i].norm(), 1.0f, 1e-4f);
    EXPECT_LT(added.normals[i].z(), -0.99f);
    // Colour ramp 128 + 100 x / half: interpolated from neighbours at most a hole radius away.
    const double expected = 128 + 100 * added.positions[i].x() / (25 * kSpacing);
    EXPECT_NEAR(added.colors[i].r, expected, 100 * (1.6 * kHole) / (25 * kSpacing));
    EXPECT_EQ(added.colors[i].g, 50);
    // Radii on the scale of the spacing (the sparse first fill is a little coarser).
    EXPECT_GT(added.radii[i], 0.7 * kSpacing);
    EXPECT_LT(added.radii[i], 4.0 * kSpacing);
  }
}

// --- 3. Edge cases -------------------------------------------------------------------------

TEST(SprayTest, EmptySetAddsNothing) {
  ViewFixture f(PointSet(kOrigin), 1.0f);
  SprayReport report;
  absl::StatusOr<Edit> edit = Spray(f, HoleBrush(), Options(), &report);
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_TRUE(edit->empty());
  EXPECT_EQ(report.vicinity, 0u);
  EXPECT_EQ(report.candidates, 0u);
}

TEST(SprayTest, BrushInEmptySpaceAddsNothingAndSaysWhy) {
  ViewFixture f(NoisyPlane(25 * kSpacing, 0.0, kHole, /*radii=*/true, 3));
  SprayReport report;
  const Brush far = Ellipsoid(Eigen::Vector3d(0, 0, 5.0), 0.05, 0.05, 0.05);
  absl::StatusOr<Edit> edit = Spray(f, far, Options(), &report);
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_TRUE(edit->empty());
  EXPECT_EQ(report.vicinity, 0u);
  EXPECT_EQ(report.added, 0u);
}

TEST(SprayTest, BrushAboveTheSurfaceProjectsOutsideAndAddsNothing) {
  // Near enough for a vicinity, but every projection lands below the brush.
  ViewFixture f(NoisyPlane(25 * kSpacing, 0.0, kHole, /*radii=*/true, 3));
  SprayReport report;
  const Brush above =
      Ellipsoid(Eigen::Vector3d(0, 0, 4 * kSpacing), 4 * kSpacing, 4 * kSpacing, 2 * kSpacing);
  absl::StatusOr<Edit> edit = Spray(f, above, Options(), &report);
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_TRUE(edit->empty());
  EXPECT_GT(report.vicinity, 0u);
  EXPECT_EQ(report.outside + report.unprojected, report.candidates);
}

TEST(SprayTest, SetWithoutRadiiEstimatesThemForTheVicinity) {
  ViewFixture with(NoisyPlane(25 * kSpacing, 0.05 * kSpacing, kHole, /*radii=*/true, 3));
  ViewFixture without(NoisyPlane(25 * kSpacing, 0.05 * kSpacing, kHole, /*radii=*/false, 3));
  SprayReport report_with, report_without;
  absl::StatusOr<Edit> a = Spray(with, HoleBrush(), Options(), &report_with);
  absl::StatusOr<Edit> b = Spray(without, HoleBrush(), Options(), &report_without);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(report_with.radii_estimated, 0u);
  EXPECT_EQ(report_without.radii_estimated, report_without.vicinity);
  // The on-the-fly radii are the `radii` tool's over the vicinity (they differ from the
  // set-wide ones only near the vicinity's border): about as many points, and the edit keeps
  // the schema (no radius column).
  EXPECT_TRUE(b->added.radii.empty());
  EXPECT_GT(b->added.size(), 10u);
  EXPECT_NEAR(static_cast<double>(b->added.size()), static_cast<double>(a->added.size()),
              0.25 * a->added.size());
}

TEST(SprayTest, TinyAndDegenerateInputs) {
  // One point: nothing to fit a surface to.
  {
    PointSet set(kOrigin);
    set.Add(Eigen::Vector3f::Zero());
    ViewFixture f(std::move(set), 0.1f);
    SprayReport report;
    absl::StatusOr<Edit> edit = Spray(f, HoleBrush(), Options(), &report);
    ASSERT_TRUE(edit.ok()) << edit.status();
    EXPECT_TRUE(edit->empty());
    EXPECT_EQ(report.unprojected, report.candidates);
  }
  // k >= n, duplicates and a NaN in the vicinity: finite output, no crash.
  {
    PointSet set(kOrigin);
    for (int i = 0; i < 5; ++i) set.Add(Eigen::Vector3f(i * kSpacing, (i % 2) * kSpacing, 0));
    set.Add(Eigen::Vector3f(0, 0, 0));
    const float nan = std::numeric_limits<float>::quiet_NaN();
    set.Add(Eigen::Vector3f(nan, 0, 0));
    ViewFixture f(std::move(set), 0.1f);
    SprayOptions o = Options();
    o.k = 64;
    absl::StatusOr<Edit> edit =
        Spray(f, Ellipsoid(Eigen::Vector3d(0.02, 0.005, 0.0), 0.03, 0.03, 0.01), o);
    ASSERT_TRUE(edit.ok()) << edit.status();
    for (const Eigen::Vector3f& p : edit->added.positions) EXPECT_TRUE(p.allFinite());
  }
}

// --- 4. Invalid options --------------------------------------------------------------------

TEST(SprayTest, InvalidOptionsAreInvalidArgument) {
  ViewFixture f(NoisyPlane(10 * kSpacing, 0.0, 0.0, true, 1));
  auto code = [&](const SprayOptions& o) { return Spray(f, HoleBrush(), o).status().code(); };
  const auto kInvalid = absl::StatusCode::kInvalidArgument;
  SprayOptions o;
  o.count = 0;
  EXPECT_EQ(code(o), kInvalid);
  o.count = SprayOptions::kMaxCount + 1;
  EXPECT_EQ(code(o), kInvalid);
  o = SprayOptions{};
  o.k = 0;
  EXPECT_EQ(code(o), kInvalid);
  o.k = SprayOptions::kMaxK + 1;
  EXPECT_EQ(code(o), kInvalid);
  o = SprayOptions{};
  o.threads = -1;
  EXPECT_EQ(code(o), kInvalid);
  o = SprayOptions{};
  o.mls.degree = 3;
  EXPECT_EQ(code(o), kInvalid);
  EXPECT_THAT(std::string(Spray(f, HoleBrush(), o).status().message()), HasSubstr("mls."));
  o = SprayOptions{};
  o.mls.h = -1.0;
  EXPECT_EQ(code(o), kInvalid);
  Brush flat = HoleBrush();
  flat.half_extents.z() = 0.0;
  EXPECT_EQ(Spray(f, flat, SprayOptions{}).status().code(), kInvalid);

  SprayCoverageTest test;
  EXPECT_TRUE(ParseSprayCoverageTest("mean", &test));
  EXPECT_EQ(test, SprayCoverageTest::kMean);
  EXPECT_TRUE(ParseSprayCoverageTest("guarded", &test));
  EXPECT_EQ(test, SprayCoverageTest::kGuarded);
  EXPECT_FALSE(ParseSprayCoverageTest("max", &test));
}

TEST(SprayTest, RegistryNeedsABrushAndChecksItsParameters) {
  ViewFixture f(NoisyPlane(25 * kSpacing, 0.05 * kSpacing, kHole, true, 3));
  // Refused when parsed, and by RunTool for a request built by hand.
  for (const char* step : {"spray", "spray scope=selection", "spray scope=all"}) {
    absl::StatusOr<ToolRequest> request = ParseToolStep(step);
    EXPECT_EQ(request.status().code(), absl::StatusCode::kInvalidArgument) << step;
    EXPECT_THAT(std::string(request.status().message()), HasSubstr("brush")) << step;
  }
  for (ToolScope::Kind kind : {ToolScope::Kind::kAll, ToolScope::Kind::kSelection}) {
    ToolRequest request;
    request.tool = "spray";
    request.scope.kind = kind;
    absl::StatusOr<Edit> edit = RunTool(request, f.view());
    EXPECT_EQ(edit.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(std::string(edit.status().message()), HasSubstr("brush"));
  }
  for (const char* step :
       {"spray brush=ellipsoid:0,0,0,1,1,1 count=0", "spray brush=ellipsoid:0,0,0,1,1,1 k=65",
        "spray brush=ellipsoid:0,0,0,1,1,1 seed=-1", "spray brush=ellipsoid:0,0,0,1,1,1 test=max",
        "spray brush=ellipsoid:0,0,0,1,1,1 degree=3", "spray brush=ellipsoid:0,0,0,1,1,1 h_scale=0",
        "spray brush=ellipsoid:0,0,0,1,1,1 h_scale=auto",
        "spray brush=ellipsoid:0,0,0,1,1,1 radius=1"}) {
    EXPECT_EQ(ParseToolStep(step).status().code(), absl::StatusCode::kInvalidArgument) << step;
  }
  const Brush b = HoleBrush();
  absl::StatusOr<ToolRequest> request = ParseToolStep(absl::StrCat(
      "spray brush=ellipsoid:", b.center.x(), ",", b.center.y(), ",", b.center.z(), ",",
      b.half_extents.x(), ",", b.half_extents.y(), ",", b.half_extents.z(), " seed=1 threads=1"));
  ASSERT_TRUE(request.ok()) << request.status();
  absl::StatusOr<Edit> via_registry = RunTool(*request, f.view());
  ASSERT_TRUE(via_registry.ok()) << via_registry.status();
  SprayOptions o = Options();
  o.seed = 1;
  absl::StatusOr<Edit> direct = Spray(f, request->scope.brush, o);
  ASSERT_TRUE(direct.ok());
  EXPECT_GT(direct->added.size(), 0u);
  EXPECT_TRUE(SameBatch(via_registry->added, direct->added));
}

// --- 5. Determinism ------------------------------------------------------------------------

TEST(SprayTest, DeterministicForASeedAndAcrossThreadCounts) {
  ViewFixture f(NoisyPlane(25 * kSpacing, 0.05 * kSpacing, kHole, true, 3));
  SprayOptions one = Options(1), four = Options(4);
  one.seed = four.seed = 42;
  absl::StatusOr<Edit> a = Spray(f, HoleBrush(), one);
  absl::StatusOr<Edit> b = Spray(f, HoleBrush(), one);
  absl::StatusOr<Edit> c = Spray(f, HoleBrush(), four);
  ASSERT_TRUE(a.ok() && b.ok() && c.ok());
  ASSERT_GT(a->added.size(), 0u);
  EXPECT_TRUE(SameBatch(a->added, b->added));
  EXPECT_TRUE(SameBatch(a->added, c->added));
  SprayOptions other = one;
  other.seed = 43;
  absl::StatusOr<Edit> d = Spray(f, HoleBrush(), other);
  ASSERT_TRUE(d.ok());
  EXPECT_NE(a->added.positions, d->added.positions);

  // seed 0: derived from the input, so a replay matches and the next stroke draws afresh.
  SprayOptions derived = Options();
  absl::StatusOr<Edit> e1 = Spray(f, HoleBrush(), derived);
  absl::StatusOr<Edit> e2 = Spray(f, HoleBrush(), derived);
  ASSERT_TRUE(e1.ok() && e2.ok());
  EXPECT_TRUE(SameBatch(e1->added, e2->added));
  Apply(&f, *e1);
  absl::StatusOr<Edit> e3 = Spray(f, HoleBrush(), derived);
  ASSERT_TRUE(e3.ok());
  EXPECT_NE(e1->added.positions, e3->added.positions);
}

// --- 6. Cancellation -----------------------------------------------------------------------

TEST(SprayTest, PreCancelledTokenChangesNothing) {
  ViewFixture f(NoisyPlane(25 * kSpacing, 0.05 * kSpacing, kHole, true, 3));
  Interrupter cancelled;
  cancelled.Cancel();
  SprayReport report;
  absl::StatusOr<Edit> edit = SprayPoints(f.view(), HoleBrush(), Options(), &cancelled, &report);
  EXPECT_EQ(edit.status().code(), absl::StatusCode::kCancelled);
  EXPECT_EQ(report.added, 0u);
}

TEST(SprayTest, CancellationDuringTheRequestYieldsCancelled) {
  ViewFixture f(NoisyPlane(25 * kSpacing, 0.05 * kSpacing, kHole, true, 3));
  // The first progress report (after the first block of projections) cancels the request.
  Interrupter* self = nullptr;
  std::size_t reports = 0;
  Interrupter interrupter([&](std::string_view, double) {
    ++reports;
    self->Cancel();
  });
  self = &interrupter;
  SprayOptions o = Options();
  o.count = SprayOptions::kMaxCount;
  absl::StatusOr<Edit> edit = SprayPoints(f.view(), HoleBrush(), o, &interrupter);
  EXPECT_EQ(edit.status().code(), absl::StatusCode::kCancelled);
  EXPECT_GE(reports, 1u);
}

// --- 7. Invariants -------------------------------------------------------------------------

TEST(SprayTest, OnlyAddsPointsInsideTheBrushWithFreshIds) {
  ViewFixture f(NoisyPlane(25 * kSpacing, 0.05 * kSpacing, kHole, true, 3));
  const PointSet before = f.points;
  const Brush brush = HoleBrush();
  absl::StatusOr<Edit> edit = Spray(f, brush, Options());
  ASSERT_TRUE(edit.ok()) << edit.status();
  EXPECT_TRUE(edit->removed.empty());
  EXPECT_TRUE(edit->changed.empty());
  EXPECT_EQ(edit->add_columns, 0u);
  ASSERT_GT(edit->added.size(), 0u);
  for (const Eigen::Vector3f& p : edit->added.positions) {
    EXPECT_TRUE(OracleContains(brush, f.points.ToWorld(p)));
  }
  Apply(&f, *edit);
  // Every original point is where it was, with its attributes; new ids follow the old ones.
  EXPECT_EQ(f.points.size(), before.size() + edit->added.size());
  for (Slot s = 0; s < before.slot_count(); ++s) {
    const PointId id = before.id(s);
    const Slot t = f.points.SlotOf(id);
    ASSERT_NE(t, kNoSlot);
    EXPECT_EQ(f.points.positions()[t], before.positions()[s]);
    EXPECT_EQ(f.points.radii()[t], before.radii()[s]);
    EXPECT_EQ(f.points.colors()[t], before.colors()[s]);
  }
  for (Slot s = 0; s < f.points.slot_count(); ++s) {
    if (!before.Contains(f.points.id(s))) {
      EXPECT_GE(f.points.id(s), before.next_id());
    }
  }
}

}  // namespace
}  // namespace scanclean
