#include "server/core/mls.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <functional>
#include <limits>
#include <map>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "gtest/gtest.h"
#include "server/core/hash_grid.h"
#include "server/core/interrupter.h"
#include "server/core/point_set.h"
#include "server/core/row_fit.h"
#include "server/core/simd.h"

namespace scanclean {
namespace {

using Vec = Eigen::Vector3f;

PointSet SetOf(const std::vector<Vec>& points) {
  PointSet set;
  for (const Vec& p : points) set.Add(p);
  return set;
}

std::vector<Slot> AllSlots(const PointSet& set) {
  std::vector<Slot> slots;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) slots.push_back(s);
  }
  return slots;
}

MlsSurface SurfaceOf(const PointSet& set, const MlsOptions& options = {}) {
  absl::StatusOr<MlsSurface> surface = MlsSurface::Build(set, AllSlots(set), options);
  EXPECT_TRUE(surface.ok()) << surface.status();
  return std::move(surface).value();
}

// A (2n+1)^2 grid of spacing `s` centred on the origin, lifted by z = f(x, y).
template <typename F>
std::vector<Vec> GridSurface(int n, float s, F&& f) {
  std::vector<Vec> out;
  for (int i = -n; i <= n; ++i) {
    for (int j = -n; j <= n; ++j) {
      const float x = i * s;
      const float y = j * s;
      out.emplace_back(x, y, f(x, y));
    }
  }
  return out;
}

// GridSurface(n, s, f) with every point moved by uniform noise of up to `jitter` along x and y
// and Gaussian noise of deviation `sigma` along z (seed `seed`).
template <typename F>
std::vector<Vec> JitteredGrid(int n, float s, F&& f, float jitter, float sigma, unsigned seed) {
  std::vector<Vec> points = GridSurface(n, s, std::forward<F>(f));
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> shift(-jitter, jitter);
  std::normal_distribution<float> noise(0.0f, sigma);
  for (Vec& p : points) p += Vec(shift(rng), shift(rng), noise(rng));
  return points;
}

// The projections of `points` onto the surface of `set` built with `options` (two threads).
std::vector<MlsProjection> ProjectAllWith(const PointSet& set, const std::vector<Vec>& points,
                                          const MlsOptions& options) {
  absl::StatusOr<std::vector<MlsProjection>> projected =
      ProjectAll(SurfaceOf(set, options), points, {}, 2, nullptr, nullptr);
  if (!projected.ok()) {
    ADD_FAILURE() << projected.status();
    return {};
  }
  return *std::move(projected);
}

// `n` points evenly spread over the sphere of radius `r` about the origin (Fibonacci lattice).
std::vector<Vec> Sphere(int n, float r) {
  std::vector<Vec> out;
  const double golden = M_PI * (3.0 - std::sqrt(5.0));
  for (int i = 0; i < n; ++i) {
    const double z = 1.0 - (2.0 * i + 1.0) / n;
    const double rho = std::sqrt(1.0 - z * z);
    const double phi = golden * i;
    out.emplace_back(static_cast<float>(r * rho * std::cos(phi)),
                     static_cast<float>(r * rho * std::sin(phi)), static_cast<float>(r * z));
  }
  return out;
}

TEST(MlsOptionsTest, ValidateNamesFieldAndBound) {
  EXPECT_TRUE(Validate(MlsOptions{}).ok());
  auto expect_invalid = [](MlsOptions o, const char* field) {
    const absl::Status status = Validate(o);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << field;
    EXPECT_NE(status.message().find(field), std::string::npos) << status.message();
  };
  MlsOptions o;
  o.degree = 3;
  expect_invalid(o, "degree");
  o = {};
  o.degree = 0;
  expect_invalid(o, "degree");
  o = {};
  o.h = -1.0;
  expect_invalid(o, "h ");
  o = {};
  o.h = std::numeric_limits<double>::quiet_NaN();
  expect_invalid(o, "h ");
  o = {};
  o.h_scale = -1.0;
  expect_invalid(o, "h_scale");
  o = {};
  o.h_scale = 101.0;
  expect_invalid(o, "h_scale");
  o = {};
  o.k = 2;
  expect_invalid(o, "k ");
  o = {};
  o.k = 257;
  expect_invalid(o, "k ");
  o = {};
  o.cutoff = 0.5;
  expect_invalid(o, "cutoff");
  o = {};
  o.cutoff = 7.0;
  expect_invalid(o, "cutoff");
  o = {};
  o.max_iterations = 0;
  expect_invalid(o, "max_iterations");
  o = {};
  o.tolerance = 0.0;
  expect_invalid(o, "tolerance");
  o = {};
  o.tolerance = 1.0;
  expect_invalid(o, "tolerance");

  PointSet set = SetOf({Vec(0, 0, 0)});
  o = {};
  o.k = 1;
  EXPECT_EQ(MlsSurface::Build(set, AllSlots(set), o).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(MlsTest, LaneWidthFollowsTheProcessorAndTheEnvironment) {
  // The suite runs three times: as is, with SCANCLEAN_SIMD=avx2 (the eight-lane passes of a
  // processor with AVX2 and FMA but not AVX-512) and with SCANCLEAN_SIMD=baseline (the
  // four-lane passes of a processor without AVX2 and FMA; tests/core/CMakeLists.txt).
  const bool wide = __builtin_cpu_supports("avx2") != 0 && __builtin_cpu_supports("fma") != 0;
  const bool widest =
      wide && __builtin_cpu_supports("avx512f") != 0 && __builtin_cpu_supports("avx512dq") != 0;
  EXPECT_EQ(DetectedSimdLevel(), widest ? SimdLevel::kAvx512
                                 : wide ? SimdLevel::kAvx2
                                        : SimdLevel::kBaseline);
  const char* cap = std::getenv("SCANCLEAN_SIMD");
  const std::string capped = cap != nullptr ? cap : "";
  if (capped == "baseline") {
    EXPECT_EQ(ActiveSimdLevel(), SimdLevel::kBaseline);
    EXPECT_EQ(MlsPassLanes(), 4);
    EXPECT_EQ(row_fit::RowFitLanes(), 1u);
  } else if (capped == "avx2") {
    EXPECT_EQ(ActiveSimdLevel(), wide ? SimdLevel::kAvx2 : SimdLevel::kBaseline);
    EXPECT_EQ(MlsPassLanes(), wide ? 8 : 4);
    EXPECT_EQ(row_fit::RowFitLanes(), wide ? 4u : 1u);
  } else {
    EXPECT_EQ(ActiveSimdLevel(), DetectedSimdLevel());
    EXPECT_EQ(MlsPassLanes(), widest ? 16 : wide ? 8 : 4);
    EXPECT_EQ(row_fit::RowFitLanes(), widest ? 8u : wide ? 4u : 1u);
  }
  EXPECT_STREQ(SimdLevelName(SimdLevel::kBaseline), "baseline");
  EXPECT_STREQ(SimdLevelName(SimdLevel::kAvx2), "avx2");
  EXPECT_STREQ(SimdLevelName(SimdLevel::kAvx512), "avx512");
}

TEST(MlsTest, PlaneProjectsOrthogonallyOntoThePlane) {
  // The plane z = 0.3 x - 0.2 y + 1, sampled on a grid.
  const Vec n = Vec(-0.3f, 0.2f, 1.0f).normalized();
  const PointSet set =
      SetOf(GridSurface(20, 0.05f, [](float x, float y) { return 0.3f * x - 0.2f * y + 1.0f; }));
  for (int degree : {1, 2}) {
    MlsOptions options;
    options.degree = degree;
    const MlsSurface surface = SurfaceOf(set, options);
    EXPECT_EQ(surface.size(), set.size());
    const Vec on_plane(0.1f, -0.15f, 0.3f * 0.1f + 0.2f * 0.15f + 1.0f);
    for (float offset : {0.0f, 0.01f, -0.04f, 0.1f}) {
      const Vec x = on_plane + offset * n;
      const MlsProjection p = surface.Project(x, n);
      EXPECT_EQ(p.outcome, MlsOutcome::kProjected) << degree << " " << offset;
      EXPECT_LT((p.position - on_plane).norm(), 1e-5f) << degree << " " << offset;
      EXPECT_GT(p.normal.dot(n), 1.0f - 1e-6f);
      EXPECT_GE(p.samples, 6);
      EXPECT_GT(p.h, 0.0f);
    }
    // The hint chooses the side.
    EXPECT_LT(surface.Project(on_plane, Vec(-n)).normal.dot(n), -0.999f);
  }
}

TEST(MlsTest, GlobalAndAdaptiveScale) {
  const PointSet set = SetOf(GridSurface(10, 0.1f, [](float, float) { return 0.0f; }));
  MlsOptions global;
  global.h = 0.25;
  EXPECT_FLOAT_EQ(SurfaceOf(set, global).Project(Vec(0, 0, 0.01f)).h, 0.25f);
  // Adaptive: h_scale times the mean distance to the k nearest samples. At a grid node of
  // spacing 0.1 the 9 nearest (k = 9) are the node (0), 4 edge neighbours (0.1) and 4 diagonals.
  MlsOptions adaptive;
  adaptive.k = 9;
  adaptive.h_scale = 2.0;
  const float mean = (4 * 0.1f + 4 * 0.1f * std::sqrt(2.0f)) / 9.0f;
  EXPECT_NEAR(SurfaceOf(set, adaptive).Project(Vec(0, 0, 0)).h, 2.0f * mean, 1e-5f);
  EXPECT_FLOAT_EQ(MlsSupportMargin(global, 0.1f), 0.75f);
  EXPECT_NEAR(MlsSupportMargin(adaptive, 0.1f), 3.0 * 2.0 * std::sqrt(9.0 / M_PI) * 0.1, 1e-5);
}

// The scale chosen from the data (h = 0, h_scale = 0, the default). The noise-optimal h grows
// with the noise and shrinks with the curvature: a noisy plane takes a wider h than a quiet
// ripple, and the noise estimate finds the plane's noise.
TEST(MlsScaleTest, ChosenScaleGrowsWithNoiseAndShrinksWithCurvature) {
  constexpr float kSpacing = 0.1f;
  constexpr float kSigma = 0.5f * kSpacing;
  const PointSet noisy = SetOf(JitteredGrid(
      40, kSpacing, [](float, float) { return 0.0f; }, 0.02f, kSigma, 3));
  const PointSet ripple = SetOf(JitteredGrid(
      40, kSpacing, [](float x, float y) { return 0.1f * std::sin(9.0f * x) * std::cos(7.0f * y); },
      0.02f, 0.02f * kSpacing, 4));
  const MlsSurface wide = SurfaceOf(noisy);
  const MlsSurface narrow = SurfaceOf(ripple);
  const MlsScaleReport& a = wide.scale_report();
  const MlsScaleReport& b = narrow.scale_report();
  ASSERT_TRUE(a.from_data);
  ASSERT_TRUE(b.from_data);
  EXPECT_GT(a.regions, 4u);
  EXPECT_GT(a.probes, 1000u);
  EXPECT_LE(a.h_min, a.h_median);
  EXPECT_LE(a.h_median, a.h_max);
  EXPECT_GT(a.h_median, 2.0 * b.h_median) << a.h_median << " " << b.h_median;
  // At least the paper's default width (2 spacings) on the noisy plane; at most it on the
  // ripple, whose curvature radius 1/(0.1 * 81) is about 1.2 spacings.
  EXPECT_GT(a.h_median, 2.5 * kSpacing);
  EXPECT_LT(b.h_median, 1.6 * kSpacing);
  EXPECT_NEAR(a.noise, kSigma, 0.25 * kSigma);
  // On the ripple the estimate is mostly the shape a quadratic over the smallest support
  // misses (docs/tools/smooth.md), still well below the plane's noise.
  EXPECT_LT(b.noise, 0.6 * a.noise);
  // The field is what the projections use: inside the reported range.
  const MlsProjection p = wide.Project(Vec(0.3f, -0.2f, 0.01f));
  EXPECT_EQ(p.h, static_cast<float>(wide.ChosenH(Vec(0.3f, -0.2f, 0.01f))));
  EXPECT_GE(p.h, static_cast<float>(0.999 * a.h_min));
  EXPECT_LE(p.h, static_cast<float>(1.001 * a.h_max));
  // The share of regions per candidate level adds up to one.
  double share = 0.0;
  for (double v : a.share) share += v;
  EXPECT_NEAR(share, 1.0, 1e-9);
}

// The scale from the data beats the paper's fixed width where either extreme is right: on a
// noisy sphere (which wants a wide h) and on a quiet ripple (which wants a narrow one), its
// projections end at least as close to the truth as h_scale 2 and within a tenth of the best
// of h_scale 1, 2, 4.
TEST(MlsScaleTest, ChosenScaleIsNearTheBestFixedWidth) {
  constexpr float kRadius = 1.0f;
  std::vector<Vec> sphere = Sphere(12000, kRadius);
  std::mt19937 rng(11);
  const double spacing = kRadius * std::sqrt(4.0 * M_PI / 12000.0);
  std::normal_distribution<float> noise(0.0f, static_cast<float>(0.5 * spacing));
  for (Vec& p : sphere) p += noise(rng) * p.normalized();
  const PointSet noisy = SetOf(sphere);
  auto sphere_rms = [&](const MlsOptions& o) {
    const std::vector<MlsProjection> out = ProjectAllWith(noisy, sphere, o);
    double sum = 0.0;
    for (const MlsProjection& p : out) sum += std::pow(p.position.norm() - kRadius, 2.0);
    return std::sqrt(sum / static_cast<double>(out.size()));
  };
  auto ripple_height = [](float x, float y) {
    return 0.1f * std::sin(9.0f * x) * std::cos(7.0f * y);
  };
  const std::vector<Vec> grid = JitteredGrid(40, 0.1f, ripple_height, 0.02f, 0.002f, 5);
  const PointSet ripple = SetOf(grid);
  auto ripple_rms = [&](const MlsOptions& o) {
    const std::vector<MlsProjection> out = ProjectAllWith(ripple, grid, o);
    double sum = 0.0;
    std::size_t n = 0;
    for (const MlsProjection& p : out) {
      if (std::abs(p.position.x()) > 3.0f || std::abs(p.position.y()) > 3.0f) continue;
      sum += std::pow(p.position.z() - ripple_height(p.position.x(), p.position.y()), 2.0);
      ++n;
    }
    return std::sqrt(sum / static_cast<double>(n));
  };
  for (const auto& rms : {std::function<double(const MlsOptions&)>(sphere_rms),
                          std::function<double(const MlsOptions&)>(ripple_rms)}) {
    const double chosen = rms(MlsOptions{});
    double best = std::numeric_limits<double>::infinity();
    double paper = 0.0;
    for (double h_scale : {1.0, 2.0, 4.0}) {
      MlsOptions o;
      o.h_scale = h_scale;
      const double e = rms(o);
      best = std::min(best, e);
      if (h_scale == 2.0) paper = e;
    }
    EXPECT_LE(chosen, paper) << "chosen " << chosen << " h_scale 2 " << paper;
    EXPECT_LE(chosen, 1.1 * best) << "chosen " << chosen << " best fixed " << best;
  }
}

// Explicit parameters win: a global h or an h_scale turns the choice off.
TEST(MlsScaleTest, ExplicitScalesWin) {
  const PointSet set = SetOf(JitteredGrid(
      20, 0.1f, [](float, float) { return 0.0f; }, 0.02f, 0.02f, 6));
  MlsOptions global;
  global.h = 0.25;
  MlsOptions adaptive;
  adaptive.h_scale = 2.0;
  for (const MlsOptions& o : {global, adaptive}) {
    const MlsSurface surface = SurfaceOf(set, o);
    EXPECT_FALSE(surface.scale_report().from_data);
    EXPECT_EQ(surface.scale_report().regions, 0u);
    EXPECT_EQ(surface.ChosenH(Vec(0, 0, 0)), 0.0);
  }
  EXPECT_FLOAT_EQ(SurfaceOf(set, global).Project(Vec(0, 0, 0.01f)).h, 0.25f);
  EXPECT_TRUE(SurfaceOf(set).scale_report().from_data);
}

// Below kMinScaleSamples the choice falls back to the paper's adaptive h at twice the
// k-neighbour spacing, and says so (from_data, no regions).
TEST(MlsScaleTest, FewSamplesFallBackToTheAdaptiveScale) {
  const PointSet set = SetOf(GridSurface(5, 0.1f, [](float, float) { return 0.0f; }));
  const MlsSurface surface = SurfaceOf(set);
  EXPECT_TRUE(surface.scale_report().from_data);
  EXPECT_EQ(surface.scale_report().regions, 0u);
  MlsOptions adaptive;
  adaptive.h_scale = 2.0;
  EXPECT_FLOAT_EQ(surface.Project(Vec(0, 0, 0)).h,
                  SurfaceOf(set, adaptive).Project(Vec(0, 0, 0)).h);
}

// The choice does not depend on the thread count; the statistics carry it.
TEST(MlsScaleTest, DeterministicAcrossThreadsAndReported) {
  const std::vector<Vec> points = JitteredGrid(
      30, 0.1f, [](float x, float y) { return 0.2f * std::sin(3.0f * x + y); }, 0.02f, 0.03f, 8);
  const PointSet set = SetOf(points);
  absl::StatusOr<MlsSurface> one = MlsSurface::Build(set, AllSlots(set), MlsOptions{}, 1);
  absl::StatusOr<MlsSurface> two = MlsSurface::Build(set, AllSlots(set), MlsOptions{}, 2);
  ASSERT_TRUE(one.ok() && two.ok());
  const MlsScaleReport& a = one->scale_report();
  const MlsScaleReport& b = two->scale_report();
  EXPECT_EQ(a.regions, b.regions);
  EXPECT_EQ(a.h_min, b.h_min);
  EXPECT_EQ(a.h_max, b.h_max);
  EXPECT_EQ(a.noise, b.noise);
  for (const Vec& p : points) ASSERT_EQ(one->ChosenH(p), two->ChosenH(p));

  absl::StatusOr<std::vector<MlsProjection>> projected =
      ProjectAll(*one, points, {}, 2, nullptr, nullptr);
  ASSERT_TRUE(projected.ok());
  const std::vector<double> q = ScaleQuantiles(*projected);
  ASSERT_EQ(q.size(), 5u);
  EXPECT_TRUE(std::is_sorted(q.begin(), q.end()));
  std::map<std::string, double> stats;
  AddScaleStats(a, q, &stats);
  for (const char* key :
       {"h_min", "h_p10", "h_p50", "h_p90", "h_max", "noise", "scale_probes", "scale_regions"}) {
    EXPECT_TRUE(stats.contains(key)) << key;
  }
  EXPECT_EQ(stats.at("h_p50"), q[2]);
  EXPECT_NEAR(stats.at("noise"), a.noise, 1e-3 * a.noise);  // to four significant digits
  EXPECT_TRUE(stats.contains("share_h0.80"));
  EXPECT_TRUE(stats.contains("share_h9.05"));
  EXPECT_TRUE(ScaleQuantiles({}).empty());
}

// The adaptive h comes from the candidate block of the query's cell when the k nearest lie
// inside it, else from widening gathers: both must equal h_scale times the brute-force mean
// distance to the k nearest samples, for queries on, near and far from the samples.
TEST(MlsTest, AdaptiveScaleMatchesBruteForceKnn) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> uni(-1.0f, 1.0f);
  std::vector<Vec> points;
  for (int i = 0; i < 3000; ++i) {
    const float x = uni(rng), y = uni(rng);
    // Denser on one side, so that h varies and some queries leave the block.
    const float xs = x < 0.0f ? 0.3f * x : x;
    points.emplace_back(xs, y, 0.1f * std::sin(3.0f * xs));
  }
  const PointSet set = SetOf(points);
  MlsOptions options;
  options.k = 12;
  options.h_scale = 2.0;
  const MlsSurface surface = SurfaceOf(set, options);
  std::vector<Vec> queries;
  for (int i = 0; i < 300; ++i) queries.push_back(points[rng() % points.size()]);
  for (int i = 0; i < 50; ++i) queries.emplace_back(uni(rng), uni(rng), 0.3f * uni(rng));
  queries.emplace_back(5.0f, 5.0f, 5.0f);  // far outside the grid
  for (const Vec& q : queries) {
    std::vector<float> d;
    for (const Vec& p : points) d.push_back((p - q).norm());
    std::sort(d.begin(), d.end());
    double sum = 0.0;
    for (int j = 0; j < options.k; ++j) sum += d[j];
    const double expected = options.h_scale * sum / options.k;
    EXPECT_NEAR(surface.Project(q).h, expected, 1e-5 * expected) << q.transpose();
  }
}

// ProjectAll visits the points cell by cell and shares candidate blocks; every result must be
// bitwise the one of a lone Project call, for the default adaptive and a global h.
TEST(MlsTest, ProjectAllMatchesProjectBitwise) {
  std::vector<Vec> points = Sphere(4000, 1.0f);
  std::mt19937 rng(17);
  std::normal_distribution<float> noise(0.0f, 0.02f);
  for (Vec& p : points) p += Vec(noise(rng), noise(rng), noise(rng));
  const PointSet set = SetOf(points);
  for (double h : {0.0, 0.06}) {
    MlsOptions options;
    options.h = h;
    const MlsSurface surface = SurfaceOf(set, options);
    const auto all = ProjectAll(surface, points, {}, 2);
    ASSERT_TRUE(all.ok());
    // Lone calls in reverse order, so that no call finds the block its predecessor in
    // ProjectAll left.
    for (std::size_t i = points.size(); i-- > 0;) {
      const MlsProjection p = surface.Project(points[i]);
      ASSERT_EQ(p.position, (*all)[i].position) << h << " " << i;
      ASSERT_EQ(p.normal, (*all)[i].normal) << h << " " << i;
      ASSERT_EQ(p.outcome, (*all)[i].outcome) << h << " " << i;
      ASSERT_EQ(p.iterations, (*all)[i].iterations) << h << " " << i;
    }
  }
  // The spatial order is a permutation.
  const MlsSurface surface = SurfaceOf(set);
  std::vector<std::uint32_t> order = surface.SpatialOrder(points);
  std::sort(order.begin(), order.end());
  for (std::size_t i = 0; i < order.size(); ++i) ASSERT_EQ(order[i], i);
}

TEST(MlsTest, SphereExactSamplesStayPut) {
  constexpr float kRadius = 1.0f;
  const std::vector<Vec> points = Sphere(20000, kRadius);
  const PointSet set = SetOf(points);
  const MlsSurface surface = SurfaceOf(set);
  double worst = 0.0;
  double worst_angle = 0.0;
  for (std::size_t i = 0; i < points.size(); i += 37) {
    const MlsProjection p = surface.Project(points[i]);
    ASSERT_EQ(p.outcome, MlsOutcome::kProjected);
    worst = std::max(worst, static_cast<double>((p.position - points[i]).norm()));
    const Vec radial = points[i].normalized();
    worst_angle = std::max(worst_angle, 1.0 - std::abs(static_cast<double>(p.normal.dot(radial))));
  }
  EXPECT_LT(worst, 1e-5 * kRadius);
  EXPECT_LT(worst_angle, 1e-6);
}

TEST(MlsTest, SphereNoisyProjectionFallsWellBelowTheNoise) {
  constexpr float kRadius = 2.0f;
  constexpr float kSigma = 0.005f * kRadius;
  std::vector<Vec> points = Sphere(20000, kRadius);
  std::mt19937 rng(7);
  std::normal_distribution<float> noise(0.0f, kSigma);
  double before = 0.0;
  for (Vec& p : points) {
    p += noise(rng) * p.normalized();
    before += std::pow(p.norm() - kRadius, 2.0);
  }
  before = std::sqrt(before / points.size());
  const PointSet set = SetOf(points);
  const MlsSurface surface = SurfaceOf(set);
  std::vector<Vec> xs;
  for (std::size_t i = 0; i < points.size(); i += 7) xs.push_back(points[i]);
  MlsStats stats;
  const absl::StatusOr<std::vector<MlsProjection>> projected =
      ProjectAll(surface, xs, {}, 2, nullptr, &stats);
  ASSERT_TRUE(projected.ok()) << projected.status();
  EXPECT_EQ(stats.total(), xs.size());
  EXPECT_EQ(stats.projected, xs.size());
  double after = 0.0;
  for (const MlsProjection& p : *projected) after += std::pow(p.position.norm() - kRadius, 2.0);
  after = std::sqrt(after / xs.size());
  EXPECT_NEAR(before, kSigma, 0.05 * kSigma);
  EXPECT_LT(after, 0.4 * before) << "before " << before << " after " << after;
}

// A projection that converged (by its step, or by the remaining distance estimated from the
// iteration's contraction) ends within a fraction of tolerance * h of where a far tighter
// iteration ends (the polynomial absorbs most of x_r's error), on noisy and on nearly
// noise-free samples. With PCL's cut weights (h = R, cutoff 1) a sample at the cutoff can
// switch the iteration to another branch: there only a few points in a thousand may end more
// than 2 tolerance * h away.
TEST(MlsTest, ConvergedProjectionsLieNearTheFixedPoint) {
  constexpr float kSpacing = 0.01f;
  for (const float sigma : {0.05f * kSpacing, 0.5f * kSpacing}) {
    for (const bool cut : {false, true}) {
      SCOPED_TRACE(testing::Message() << "noise " << sigma / kSpacing << " spacings, "
                                      << (cut ? "h = R, cutoff 1" : "the default kernel"));
      const std::vector<Vec> points = JitteredGrid(
          50, kSpacing,
          [](float x, float y) { return 0.04f * std::sin(8.0f * x) * std::cos(6.0f * y); },
          0.3f * kSpacing, sigma, 3);
      const PointSet set = SetOf(points);
      MlsOptions options;
      if (cut) {
        options.h = kSpacing * std::sqrt(32.0 / M_PI);
        options.cutoff = 1.0;
      }
      MlsOptions tight = options;
      tight.tolerance = 1e-10;
      tight.max_iterations = 200;
      const std::vector<MlsProjection> projected = ProjectAllWith(set, points, options);
      const std::vector<MlsProjection> reference = ProjectAllWith(set, points, tight);
      ASSERT_EQ(projected.size(), points.size());
      ASSERT_EQ(reference.size(), points.size());
      std::size_t compared = 0, beyond = 0;
      double worst = 0.0;
      for (std::size_t i = 0; i < points.size(); ++i) {
        const MlsProjection& a = projected[i];
        const MlsProjection& b = reference[i];
        if (a.outcome != MlsOutcome::kProjected || b.outcome != MlsOutcome::kProjected) continue;
        ++compared;
        const double error =
            static_cast<double>((a.position - b.position).norm()) / (options.tolerance * a.h);
        worst = std::max(worst, error);
        beyond += error > 2.0 ? 1 : 0;
      }
      EXPECT_GT(compared, points.size() / 3);
      if (cut) {
        EXPECT_LT(beyond, points.size() / 400) << "worst " << worst;
      } else {
        EXPECT_LT(worst, 0.5);
      }
    }
  }
}

// With PCL's cut weights (h = R, cutoff 1) a noisy scan makes some plane iterations cycle: a
// sample at the cutoff leaves and re-enters the support. Ending a cycle early must give what
// the capped iteration gives, in fewer planes.
TEST(MlsTest, CyclesEndOnThePlaneTheCapEndsOn) {
  constexpr float kSpacing = 0.01f;
  const std::vector<Vec> points = JitteredGrid(
      60, kSpacing,
      [](float x, float y) { return 0.05f * std::sin(9.0f * x) * std::cos(7.0f * y); },
      0.4f * kSpacing, 0.8f * kSpacing, 11);
  const PointSet set = SetOf(points);
  MlsOptions options;
  options.h = kSpacing * std::sqrt(32.0 / M_PI);
  options.cutoff = 1.0;
  options.tolerance = 1e-3;
  options.stop_cycles = false;
  const std::vector<MlsProjection> capped = ProjectAllWith(set, points, options);
  options.stop_cycles = true;
  const std::vector<MlsProjection> stopped = ProjectAllWith(set, points, options);
  ASSERT_EQ(capped.size(), points.size());
  ASSERT_EQ(stopped.size(), points.size());
  std::size_t capped_at_max = 0, stopped_at_max = 0, cycles = 0, escaped = 0, far = 0;
  double capped_planes = 0.0, stopped_planes = 0.0;
  for (std::size_t i = 0; i < points.size(); ++i) {
    const MlsProjection& a = capped[i];
    const MlsProjection& b = stopped[i];
    capped_planes += a.iterations;
    stopped_planes += b.iterations;
    capped_at_max += a.iterations == options.max_iterations ? 1 : 0;
    stopped_at_max += b.iterations == options.max_iterations ? 1 : 0;
    if (a.iterations != b.iterations) {
      ++cycles;
      // Counted as not converged, as the cap; a near-cycle that the capped iteration escapes
      // later is counted as converged there.
      escaped += b.outcome != a.outcome ? 1 : 0;
      EXPECT_EQ(b.outcome, MlsOutcome::kNotConverged) << "point " << i;
    }
    if ((a.position - b.position).norm() > 0.01f * options.h) ++far;
  }
  // The test exercises cycles, and stopping them saves planes.
  EXPECT_GT(capped_at_max, points.size() / 50);
  EXPECT_LT(stopped_at_max * 5, capped_at_max);
  EXPECT_GT(cycles, points.size() / 50);
  EXPECT_LT(stopped_planes, 0.85 * capped_planes);
  // Same results (within a hundredth of h) but for a few points whose iteration was not a
  // clean cycle.
  EXPECT_LT(escaped, cycles / 50) << escaped << " of " << cycles << " stopped cycles escaped";
  EXPECT_LT(far, cycles / 20) << far << " of " << cycles << " stopped cycles moved";
}

// Samples spread so far apart for the cell size that the cells of the bounds cannot be
// numbered in 32 bits: the grid sorts by its 63-bit keys instead, with the same projections
// near the patch as a surface of the patch alone (the far samples are in no support).
TEST(MlsTest, GridOfAHugeExtentSortsByFullKeys) {
  std::vector<Vec> patch =
      GridSurface(20, 0.01f, [](float x, float y) { return 0.3f * x * x - 0.2f * y * y; });
  std::vector<Vec> spread = patch;
  for (float x : {-1e4f, 1e4f}) {
    for (float y : {-1e4f, 1e4f}) {
      for (float z : {-1e4f, 1e4f}) spread.emplace_back(x, y, z);
    }
  }
  MlsOptions options;
  options.h = 0.03;
  const PointSet patch_set = SetOf(patch);
  const PointSet spread_set = SetOf(spread);
  const MlsSurface alone = SurfaceOf(patch_set, options);
  const MlsSurface wide = SurfaceOf(spread_set, options);
  ASSERT_EQ(wide.size(), spread.size());
  for (std::size_t i = 0; i < patch.size(); i += 13) {
    const MlsProjection a = alone.Project(patch[i]);
    const MlsProjection b = wide.Project(patch[i]);
    ASSERT_EQ(a.outcome, b.outcome) << "point " << i;
    EXPECT_EQ(a.samples, b.samples) << "point " << i;
    EXPECT_LT((a.position - b.position).norm(), 1e-5f) << "point " << i;
  }
}

TEST(MlsTest, ParaboloidIsReproducedByDegreeTwoOnly) {
  // z = a x^2 + b x y + c y^2 on a grid symmetric about the apex: the reference plane above
  // the apex is horizontal, so the quadratic over it is the paraboloid itself.
  auto f = [](float x, float y) { return 0.8f * x * x + 0.3f * x * y + 0.5f * y * y; };
  const PointSet set = SetOf(GridSurface(20, 0.02f, f));
  MlsOptions quadratic;
  quadratic.h = 0.06;
  MlsOptions linear = quadratic;
  linear.degree = 1;
  const MlsSurface q = SurfaceOf(set, quadratic);
  const MlsSurface l = SurfaceOf(set, linear);
  for (float dz : {0.0f, 0.01f, -0.02f}) {
    const Vec x(0, 0, dz);
    const MlsProjection pq = q.Project(x, Vec::UnitZ());
    const MlsProjection pl = l.Project(x, Vec::UnitZ());
    EXPECT_EQ(pq.outcome, MlsOutcome::kProjected);
    EXPECT_EQ(pl.outcome, MlsOutcome::kProjected);
    EXPECT_LT(pq.position.norm(), 1e-6f) << dz;
    EXPECT_GT(pq.normal.z(), 1.0f - 1e-6f);
    // The plane lies at the weighted mean height, about (a + c) h^2 / 2 above the apex.
    EXPECT_GT(pl.position.z(), 0.25f * 1.3f * 0.06f * 0.06f) << dz;
    EXPECT_LT(std::abs(pl.position.x()) + std::abs(pl.position.y()), 1e-6f);
  }
  // Away from the apex the quadratic still follows the surface much more closely.
  double err_q = 0.0;
  double err_l = 0.0;
  for (float x0 : {-0.1f, 0.05f, 0.12f}) {
    for (float y0 : {-0.08f, 0.03f}) {
      const Vec x(x0, y0, f(x0, y0) + 0.005f);
      const MlsProjection pq = q.Project(x);
      const MlsProjection pl = l.Project(x);
      err_q =
          std::max<double>(err_q, std::abs(pq.position.z() - f(pq.position.x(), pq.position.y())));
      err_l =
          std::max<double>(err_l, std::abs(pl.position.z() - f(pl.position.x(), pl.position.y())));
    }
  }
  EXPECT_LT(err_q, 0.05 * err_l) << err_q << " vs " << err_l;
}

// The shrunk fit (MlsOptions::shrink) keeps curvature that stands out of the noise: on the
// noise-free paraboloid it still reproduces the apex exactly, where the plane lies far above.
TEST(MlsTest, ShrunkFitKeepsCurvatureWithoutNoise) {
  auto f = [](float x, float y) { return 0.8f * x * x + 0.3f * x * y + 0.5f * y * y; };
  const PointSet set = SetOf(GridSurface(20, 0.02f, f));
  MlsOptions shrunk;
  shrunk.h = 0.06;
  shrunk.shrink = true;
  const MlsSurface s = SurfaceOf(set, shrunk);
  for (float dz : {0.0f, 0.01f, -0.02f}) {
    const MlsProjection p = s.Project(Vec(0, 0, dz), Vec::UnitZ());
    EXPECT_EQ(p.outcome, MlsOutcome::kProjected);
    EXPECT_LT(p.position.norm(), 1e-6f) << dz;
    EXPECT_GT(p.normal.z(), 1.0f - 1e-6f);
  }
}

// RMS distance to z = f(x, y) of the projections of the samples of a noisy grid over it.
template <typename F>
double GridProjectionRms(F&& f, float sigma, const MlsOptions& options) {
  const std::vector<Vec> points = JitteredGrid(30, 0.02f, f, 0.005f, sigma, 11);
  const PointSet set = SetOf(points);
  std::vector<Vec> inner;  // away from the grid's border, where the support is one-sided
  for (const Vec& p : points) {
    if (std::max(std::abs(p.x()), std::abs(p.y())) < 0.4f) inner.push_back(p);
  }
  const std::vector<MlsProjection> projected = ProjectAllWith(set, inner, options);
  double sum = 0.0;
  for (const MlsProjection& p : projected) {
    sum += std::pow(p.position.z() - f(p.position.x(), p.position.y()), 2.0);
  }
  return projected.empty() ? 0.0 : std::sqrt(sum / projected.size());
}

// On a noisy plane the quadratic terms fit only noise: the shrunk fit ends close to the plane
// fit, far below the variance of the degree-2 height (4x the plane's for equal weights on a
// disc). On a surface whose curvature stands well out of the noise it stays with degree 2,
// far below the plane's bias.
TEST(MlsTest, ShrunkFitFollowsTheDegreeTheSamplesSupport) {
  MlsOptions quadratic;
  quadratic.h = 0.06;
  quadratic.cutoff = 2.0;
  MlsOptions linear = quadratic;
  linear.degree = 1;
  MlsOptions shrunk = quadratic;
  shrunk.shrink = true;

  auto plane = [](float, float) { return 0.0f; };
  const double plane_q = GridProjectionRms(plane, 0.004f, quadratic);
  const double plane_l = GridProjectionRms(plane, 0.004f, linear);
  const double plane_s = GridProjectionRms(plane, 0.004f, shrunk);
  EXPECT_LT(plane_s, 0.8 * plane_q) << plane_l << " " << plane_s << " " << plane_q;
  EXPECT_LT(plane_s, 1.3 * plane_l) << plane_l << " " << plane_s << " " << plane_q;

  auto bowl = [](float x, float y) { return 2.0f * (x * x + y * y); };
  const double bowl_q = GridProjectionRms(bowl, 0.0005f, quadratic);
  const double bowl_l = GridProjectionRms(bowl, 0.0005f, linear);
  const double bowl_s = GridProjectionRms(bowl, 0.0005f, shrunk);
  EXPECT_LT(bowl_s, 1.1 * bowl_q) << bowl_l << " " << bowl_s << " " << bowl_q;
  EXPECT_LT(bowl_s, 0.4 * bowl_l) << bowl_l << " " << bowl_s << " " << bowl_q;
}

TEST(MlsTest, FallbacksAreFiniteAndDocumented) {
  MlsOptions options;
  options.h = 0.1;
  const Vec x(0.01f, 0.02f, 0.03f);
  const Vec hint(0, 0, 2);

  // Empty surface.
  PointSet empty;
  MlsSurface none = SurfaceOf(empty, options);
  EXPECT_EQ(none.size(), 0u);
  MlsProjection p = none.Project(x, hint);
  EXPECT_EQ(p.outcome, MlsOutcome::kUnchanged);
  EXPECT_EQ(p.position, x);
  EXPECT_EQ(p.normal, Vec::UnitZ());
  EXPECT_EQ(none.Project(x).normal, Vec::Zero());

  // One and two points.
  for (int n : {1, 2}) {
    std::vector<Vec> pts;
    for (int i = 0; i < n; ++i) pts.emplace_back(0.02f * i, 0, 0);
    const PointSet set = SetOf(pts);
    p = SurfaceOf(set, options).Project(x, hint);
    EXPECT_EQ(p.outcome, MlsOutcome::kUnchanged) << n;
    EXPECT_EQ(p.position, x);
  }

  // Collinear samples: no plane.
  {
    std::vector<Vec> line;
    for (int i = -10; i <= 10; ++i) line.push_back(Vec(1, 2, 0.5f).normalized() * 0.01f * i);
    const PointSet set = SetOf(line);
    p = SurfaceOf(set, options).Project(x, hint);
    EXPECT_EQ(p.outcome, MlsOutcome::kUnchanged);
    EXPECT_EQ(p.position, x);
    MlsOptions adaptive;
    EXPECT_EQ(SurfaceOf(set, adaptive).Project(x).outcome, MlsOutcome::kUnchanged);
  }

  // Coincident duplicates, with the global and the adaptive scale (h = 0 at the duplicates).
  {
    const PointSet set = SetOf(std::vector<Vec>(20, Vec(0, 0, 0)));
    p = SurfaceOf(set, options).Project(x);
    EXPECT_EQ(p.outcome, MlsOutcome::kUnchanged);
    EXPECT_EQ(p.position, x);
    p = SurfaceOf(set, MlsOptions{}).Project(Vec(0, 0, 0));
    EXPECT_EQ(p.outcome, MlsOutcome::kUnchanged);
    EXPECT_TRUE(p.position.allFinite());
    EXPECT_EQ(p.h, 0.0f);
  }

  // Five coplanar samples: enough for the plane, too few for the quadratic.
  {
    const PointSet set = SetOf(
        {Vec(0, 0, 0), Vec(0.05f, 0, 0), Vec(0, 0.05f, 0), Vec(-0.05f, 0, 0), Vec(0, -0.05f, 0)});
    p = SurfaceOf(set, options).Project(x, hint);
    EXPECT_EQ(p.outcome, MlsOutcome::kPlaneFallback);
    EXPECT_NEAR(p.position.z(), 0.0f, 1e-6f);
    EXPECT_NEAR(p.position.x(), x.x(), 1e-6f);
    EXPECT_GT(p.normal.z(), 0.999f);
  }

  // Far from every sample.
  {
    const PointSet set = SetOf(GridSurface(5, 0.02f, [](float, float) { return 0.0f; }));
    p = SurfaceOf(set, options).Project(Vec(5, 5, 5), hint);
    EXPECT_EQ(p.outcome, MlsOutcome::kUnchanged);
    EXPECT_EQ(p.position, Vec(5, 5, 5));
  }

  // Non-finite samples are skipped; a non-finite x comes back as it is.
  {
    std::vector<Vec> pts = GridSurface(5, 0.02f, [](float, float) { return 0.0f; });
    pts.push_back(Vec(std::numeric_limits<float>::quiet_NaN(), 0, 0));
    pts.push_back(Vec(0, std::numeric_limits<float>::infinity(), 0));
    const PointSet set = SetOf(pts);
    const MlsSurface surface = SurfaceOf(set, options);
    EXPECT_EQ(surface.size(), pts.size() - 2);
    p = surface.Project(Vec(0.01f, 0.01f, 0.01f));
    EXPECT_EQ(p.outcome, MlsOutcome::kProjected);
    EXPECT_TRUE(p.position.allFinite());
    p = surface.Project(Vec(std::numeric_limits<float>::quiet_NaN(), 0, 0), hint);
    EXPECT_EQ(p.outcome, MlsOutcome::kUnchanged);
    EXPECT_EQ(p.normal, Vec::UnitZ());
  }
}

TEST(MlsTest, OneSidedNeighbourhoodAtABorder) {
  // The half plane x >= 0 of z = 0.
  std::vector<Vec> pts;
  for (int i = 0; i <= 20; ++i) {
    for (int j = -20; j <= 20; ++j) pts.emplace_back(0.02f * i, 0.02f * j, 0.0f);
  }
  const PointSet set = SetOf(pts);
  MlsOptions options;
  options.h = 0.06;
  const MlsSurface surface = SurfaceOf(set, options);
  // On the border: still on the plane, whichever way it was fitted.
  MlsProjection p = surface.Project(Vec(0, 0.01f, 0.01f));
  EXPECT_NE(p.outcome, MlsOutcome::kUnchanged);
  EXPECT_NEAR(p.position.z(), 0.0f, 1e-6f);
  EXPECT_NEAR(p.position.x(), 0.0f, 1e-6f);
  // Beyond the border the samples are all on one side: the quadratic would extrapolate, so
  // the point goes onto the reference plane.
  p = surface.Project(Vec(-0.1f, 0.01f, 0.01f), Vec::UnitZ());
  EXPECT_EQ(p.outcome, MlsOutcome::kPlaneFallback);
  EXPECT_NEAR(p.position.z(), 0.0f, 1e-6f);
  EXPECT_NEAR(p.position.x(), -0.1f, 1e-6f);
  EXPECT_GT(p.normal.z(), 0.999f);
}

TEST(MlsTest, NormalsOrientBySampleNormalsWithoutHint) {
  PointSet set = SetOf(GridSurface(10, 0.02f, [](float x, float) { return 0.2f * x; }));
  set.EnableNormals();
  const Vec down = -Vec(-0.2f, 0.0f, 1.0f).normalized();
  for (Slot s = 0; s < set.slot_count(); ++s) set.mutable_normals()[s] = down;
  const MlsSurface surface = SurfaceOf(set);
  const MlsProjection p = surface.Project(Vec(0.01f, 0, 0.05f));
  EXPECT_EQ(p.outcome, MlsOutcome::kProjected);
  EXPECT_GT(p.normal.dot(down), 0.999f);
  // A hint overrides the sample normals.
  EXPECT_LT(surface.Project(Vec(0.01f, 0, 0.05f), Vec(0, 0, 1)).normal.dot(down), -0.999f);
}

TEST(MlsTest, ProjectAllIsDeterministicAcrossThreads) {
  std::vector<Vec> points = Sphere(5000, 1.0f);
  std::mt19937 rng(11);
  std::normal_distribution<float> noise(0.0f, 0.01f);
  for (Vec& p : points) p += Vec(noise(rng), noise(rng), noise(rng));
  const PointSet set = SetOf(points);
  const MlsSurface surface = SurfaceOf(set);
  std::vector<Vec> hints;
  for (const Vec& p : points) hints.push_back(p.normalized());
  MlsStats s1;
  MlsStats s4;
  const auto one = ProjectAll(surface, points, hints, 1, nullptr, &s1);
  const auto four = ProjectAll(surface, points, hints, 4, nullptr, &s4);
  ASSERT_TRUE(one.ok());
  ASSERT_TRUE(four.ok());
  ASSERT_EQ(one->size(), points.size());
  for (std::size_t i = 0; i < points.size(); ++i) {
    ASSERT_EQ((*one)[i].position, (*four)[i].position) << i;
    ASSERT_EQ((*one)[i].normal, (*four)[i].normal) << i;
    ASSERT_EQ((*one)[i].outcome, (*four)[i].outcome) << i;
    ASSERT_GT((*one)[i].normal.dot(hints[i]), 0.0f);
  }
  EXPECT_EQ(s1.projected, s4.projected);
  EXPECT_EQ(s1.total(), points.size());
  // ProjectAll agrees with Project.
  EXPECT_EQ((*one)[123].position, surface.Project(points[123], hints[123]).position);
}

TEST(MlsTest, ProjectAllCancelsAndChecksHints) {
  const PointSet set = SetOf(GridSurface(10, 0.02f, [](float, float) { return 0.0f; }));
  const MlsSurface surface = SurfaceOf(set);
  const std::vector<Vec> xs(100, Vec(0, 0, 0.01f));
  Interrupter cancelled;
  cancelled.Cancel();
  MlsStats stats;
  EXPECT_EQ(ProjectAll(surface, xs, {}, 2, &cancelled, &stats).status().code(),
            absl::StatusCode::kCancelled);
  EXPECT_EQ(stats.total(), 0u);
  const std::vector<Vec> two_hints(2, Vec::UnitZ());
  EXPECT_EQ(ProjectAll(surface, xs, two_hints).status().code(), absl::StatusCode::kInvalidArgument);
  const auto empty = ProjectAll(surface, {}, {});
  ASSERT_TRUE(empty.ok());
  EXPECT_TRUE(empty->empty());
}

TEST(MlsTest, IndexReportsPointSetSlots) {
  PointSet set = SetOf(GridSurface(5, 0.1f, [](float, float) { return 0.0f; }));
  // Use only every other slot.
  std::vector<Slot> slots;
  for (Slot s = 0; s < set.slot_count(); s += 2) slots.push_back(s);
  const auto surface = MlsSurface::Build(set, slots, MlsOptions{});
  ASSERT_TRUE(surface.ok());
  EXPECT_EQ(surface->size(), slots.size());
  std::vector<Neighbor> nb;
  surface->index().Knn(set.positions()[8], 1, &nb);
  ASSERT_EQ(nb.size(), 1u);
  EXPECT_EQ(nb[0].slot, 8u);
  surface->index().Knn(set.positions()[9], 1, &nb);
  ASSERT_EQ(nb.size(), 1u);
  EXPECT_NE(nb[0].slot, 9u);
  EXPECT_EQ(nb[0].slot % 2, 0u);
}

TEST(MlsTest, SlotsNearMatchesBruteForce) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> uni(0.0f, 1.0f);
  PointSet set;
  for (int i = 0; i < 3000; ++i) set.Add(Vec(uni(rng), uni(rng), uni(rng)));
  for (PointId id = 0; id < 3000; id += 5) set.Erase(id);
  HashGrid grid(0.07f);
  grid.Build(set);
  const Eigen::AlignedBox3f box(Vec(0.2f, 0.3f, 0.1f), Vec(0.4f, 0.35f, 0.6f));
  const float margin = 0.05f;
  const std::vector<Slot> near = SlotsNear(set, grid, box, margin);
  std::vector<Slot> brute;
  const Eigen::AlignedBox3f grown(box.min() - Vec::Constant(margin),
                                  box.max() + Vec::Constant(margin));
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s) && grown.contains(set.positions()[s])) brute.push_back(s);
  }
  EXPECT_FALSE(brute.empty());
  EXPECT_EQ(near, brute);
  EXPECT_TRUE(SlotsNear(set, grid, Eigen::AlignedBox3f(), 1.0f).empty());
}

}  // namespace
}  // namespace scanclean
