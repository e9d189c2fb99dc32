#include "server/core/miniball.h"

#include <Eigen/Dense>
#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "gtest/gtest.h"

namespace scanclean {
namespace {

using Vec = Eigen::Vector3d;

struct OracleSphere {
  Vec center = Vec::Zero();
  double radius = std::numeric_limits<double>::infinity();
};

// The sphere through `support` with its centre in their affine hull, or false when the
// support is affinely dependent. Solved in long double from the Gram system.
bool Circumsphere(const std::vector<Vec>& support, Vec* center) {
  const int m = static_cast<int>(support.size()) - 1;
  if (m == 0) {
    *center = support[0];
    return true;
  }
  using LVec = Eigen::Matrix<long double, 3, 1>;
  using LMat = Eigen::Matrix<long double, Eigen::Dynamic, Eigen::Dynamic>;
  std::vector<LVec> v;
  for (int i = 1; i <= m; ++i) v.push_back((support[i] - support[0]).cast<long double>());
  LMat gram(m, m);
  Eigen::Matrix<long double, Eigen::Dynamic, 1> rhs(m);
  for (int i = 0; i < m; ++i) {
    for (int j = 0; j < m; ++j) gram(i, j) = 2 * v[i].dot(v[j]);
    rhs[i] = v[i].squaredNorm();
  }
  // Reject (near-)dependent supports: Gram determinant relative to the product of lengths.
  long double norms = 1;
  for (int i = 0; i < m; ++i) norms *= gram(i, i);
  if (std::abs(gram.determinant()) <= 1e-14L * norms) return false;
  const Eigen::Matrix<long double, Eigen::Dynamic, 1> lambda = gram.fullPivLu().solve(rhs);
  LVec c = support[0].cast<long double>();
  for (int i = 0; i < m; ++i) c += lambda[i] * v[i];
  *center = c.cast<double>();
  return true;
}

// Brute force over every 1-, 2-, 3- and 4-point support: the smallest circumsphere (centre in
// the support's affine hull) that contains all points.
OracleSphere BruteForce(const std::vector<Vec>& points) {
  OracleSphere best;
  const int n = static_cast<int>(points.size());
  double extent2 = 0.0;
  for (const Vec& a : points) {
    for (const Vec& b : points) extent2 = std::max(extent2, (a - b).squaredNorm());
  }
  auto consider = [&](const std::vector<Vec>& support) {
    Vec c;
    if (!Circumsphere(support, &c)) return;
    const double r = (support[0] - c).norm();
    if (r >= best.radius) return;
    for (const Vec& p : points) {
      if ((p - c).norm() > r + 1e-10 * std::sqrt(extent2) + 1e-300) return;
    }
    best.center = c;
    best.radius = r;
  };
  for (int a = 0; a < n; ++a) {
    consider({points[a]});
    for (int b = a + 1; b < n; ++b) {
      consider({points[a], points[b]});
      for (int c = b + 1; c < n; ++c) {
        consider({points[a], points[b], points[c]});
        for (int d = c + 1; d < n; ++d) consider({points[a], points[b], points[c], points[d]});
      }
    }
  }
  return best;
}

void ExpectMatchesOracle(const std::vector<Vec>& points, const char* what, int trial) {
  SCOPED_TRACE(testing::Message() << what << " trial " << trial << " n=" << points.size());
  const EnclosingSphere got = SmallestEnclosingSphere(std::span<const Vec>(points));
  const OracleSphere want = BruteForce(points);
  ASSERT_TRUE(std::isfinite(want.radius));
  const double scale = std::max(want.radius, 1e-12);
  EXPECT_NEAR(got.radius, want.radius, 1e-9 * scale);
  EXPECT_LE((got.center - want.center).norm(), 1e-6 * scale);
  // Containment is exact by construction.
  for (const Vec& p : points) EXPECT_LE((p - got.center).norm(), got.radius);
  EXPECT_GE(got.support_size, 1);
  EXPECT_LE(got.support_size, 4);
}

Vec RandomUnit(std::mt19937_64& rng) {
  std::normal_distribution<double> gauss;
  Vec v;
  do {
    v = Vec(gauss(rng), gauss(rng), gauss(rng));
  } while (v.norm() < 1e-6);
  return v.normalized();
}

TEST(MiniballTest, EmptyInput) {
  const EnclosingSphere s = SmallestEnclosingSphere(std::span<const Vec>());
  EXPECT_EQ(s.support_size, 0);
  EXPECT_EQ(s.radius, 0.0);
  EXPECT_EQ(s.center, Vec::Zero());
}

TEST(MiniballTest, OnePointAndDuplicates) {
  const std::vector<Vec> one = {Vec(1, 2, 3)};
  EnclosingSphere s = SmallestEnclosingSphere(std::span<const Vec>(one));
  EXPECT_EQ(s.center, Vec(1, 2, 3));
  EXPECT_EQ(s.radius, 0.0);
  EXPECT_EQ(s.support_size, 1);
  const std::vector<Vec> same(7, Vec(0.1, -0.7, 3.3));
  s = SmallestEnclosingSphere(std::span<const Vec>(same));
  EXPECT_EQ(s.center, Vec(0.1, -0.7, 3.3));
  EXPECT_EQ(s.radius, 0.0);
  EXPECT_EQ(s.support_size, 1);
}

TEST(MiniballTest, TwoPointsGiveTheDiametralSphere) {
  const std::vector<Vec> two = {Vec(0, 0, 0), Vec(2, 0, 0), Vec(2, 0, 0), Vec(0, 0, 0)};
  const EnclosingSphere s = SmallestEnclosingSphere(std::span<const Vec>(two));
  EXPECT_NEAR((s.center - Vec(1, 0, 0)).norm(), 0.0, 1e-15);
  EXPECT_DOUBLE_EQ(s.radius, 1.0);
  EXPECT_EQ(s.support_size, 2);
}

TEST(MiniballTest, CubeCornersAndRegularTetrahedron) {
  std::vector<Vec> cube;
  for (int i = 0; i < 8; ++i) cube.emplace_back(i & 1, (i >> 1) & 1, (i >> 2) & 1);
  EnclosingSphere s = SmallestEnclosingSphere(std::span<const Vec>(cube));
  EXPECT_NEAR((s.center - Vec(0.5, 0.5, 0.5)).norm(), 0.0, 1e-12);
  EXPECT_NEAR(s.radius, std::sqrt(3.0) / 2.0, 1e-12);

  const std::vector<Vec> tet = {Vec(1, 1, 1), Vec(1, -1, -1), Vec(-1, 1, -1), Vec(-1, -1, 1)};
  s = SmallestEnclosingSphere(std::span<const Vec>(tet));
  EXPECT_NEAR(s.center.norm(), 0.0, 1e-12);
  EXPECT_NEAR(s.radius, std::sqrt(3.0), 1e-12);
  EXPECT_EQ(s.support_size, 4);
}

TEST(MiniballTest, ObtuseTriangleUsesItsLongestSide) {
  const std::vector<Vec> tri = {Vec(-1, 0, 0), Vec(1, 0, 0), Vec(0, 0.2, 0)};
  const EnclosingSphere s = SmallestEnclosingSphere(std::span<const Vec>(tri));
  EXPECT_NEAR(s.center.norm(), 0.0, 1e-14);
  EXPECT_NEAR(s.radius, 1.0, 1e-14);
  EXPECT_EQ(s.support_size, 2);
}

TEST(MiniballTest, CollinearPointsUseTheExtremes) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(-3, 5);
  const Vec a(0.3, -1.2, 2.0);
  const Vec dir = Vec(1, 2, -0.5).normalized();
  std::vector<Vec> line;
  double lo = 1e9, hi = -1e9;
  for (int i = 0; i < 40; ++i) {
    const double t = u(rng);
    lo = std::min(lo, t);
    hi = std::max(hi, t);
    line.push_back(a + t * dir);
  }
  const EnclosingSphere s = SmallestEnclosingSphere(std::span<const Vec>(line));
  EXPECT_NEAR(s.radius, (hi - lo) / 2, 1e-12);
  EXPECT_LE((s.center - (a + 0.5 * (lo + hi) * dir)).norm(), 1e-9);
  EXPECT_LE(s.support_size, 2);
}

TEST(MiniballTest, CoplanarPointsKeepTheCentreInTheirPlane) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int trial = 0; trial < 50; ++trial) {
    std::vector<Vec> pts;
    for (int i = 0; i < 30; ++i) pts.emplace_back(u(rng), u(rng), 0.25);
    const EnclosingSphere s = SmallestEnclosingSphere(std::span<const Vec>(pts));
    EXPECT_DOUBLE_EQ(s.center.z(), 0.25);
    EXPECT_LE(s.support_size, 3);
  }
}

TEST(MiniballTest, CocircularPointsAreStable) {
  // Many points on one circle: every triple is a valid support of the same sphere.
  std::vector<Vec> pts;
  for (int i = 0; i < 24; ++i) {
    const double a = 2 * M_PI * i / 24.0;
    pts.emplace_back(2 + 3 * std::cos(a), -1 + 3 * std::sin(a), 4);
  }
  const EnclosingSphere s = SmallestEnclosingSphere(std::span<const Vec>(pts));
  EXPECT_NEAR(s.radius, 3.0, 1e-12);
  EXPECT_LE((s.center - Vec(2, -1, 4)).norm(), 1e-12);
}

TEST(MiniballTest, MatchesBruteForceOnRandomSets) {
  std::mt19937_64 rng(20240611);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int trial = 0; trial < 300; ++trial) {
    const int n = 1 + trial % 10;
    std::vector<Vec> pts;
    for (int i = 0; i < n; ++i) pts.emplace_back(u(rng), u(rng), u(rng));
    ExpectMatchesOracle(pts, "uniform", trial);
  }
}

TEST(MiniballTest, MatchesBruteForceOnDegenerateSets) {
  std::mt19937_64 rng(99);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int trial = 0; trial < 100; ++trial) {
    const int n = 2 + trial % 9;
    // Duplicates: a random set with every point repeated.
    std::vector<Vec> dup;
    for (int i = 0; i < n; ++i) {
      const Vec p(u(rng), u(rng), u(rng));
      dup.push_back(p);
      if (i % 2 == 0) dup.push_back(p);
    }
    ExpectMatchesOracle(dup, "duplicates", trial);
    // Collinear.
    std::vector<Vec> line;
    const Vec o(u(rng), u(rng), u(rng));
    const Vec d = RandomUnit(rng);
    for (int i = 0; i < n; ++i) line.push_back(o + u(rng) * d);
    ExpectMatchesOracle(line, "collinear", trial);
    // Coplanar, in a tilted plane.
    std::vector<Vec> plane;
    const Vec e1 = RandomUnit(rng);
    const Vec e2 = e1.cross(RandomUnit(rng)).normalized();
    for (int i = 0; i < n; ++i) plane.push_back(o + u(rng) * e1 + u(rng) * e2);
    ExpectMatchesOracle(plane, "coplanar", trial);
    // Cospherical: random points on one sphere.
    std::vector<Vec> sphere;
    for (int i = 0; i < n; ++i) sphere.push_back(o + 0.7 * RandomUnit(rng));
    ExpectMatchesOracle(sphere, "cospherical", trial);
    // Integer grid points (many exact ties and cocircular quadruples).
    std::uniform_int_distribution<int> g(0, 2);
    std::vector<Vec> grid;
    for (int i = 0; i < n; ++i) grid.emplace_back(g(rng), g(rng), g(rng));
    ExpectMatchesOracle(grid, "grid", trial);
  }
}

TEST(MiniballTest, FloatInputAndNonFinitePoints) {
  const std::vector<Eigen::Vector3f> pts = {
      Eigen::Vector3f(0, 0, 0), Eigen::Vector3f(std::nanf(""), 0, 0), Eigen::Vector3f(4, 0, 0),
      Eigen::Vector3f(2, 2, 0), Eigen::Vector3f(std::numeric_limits<float>::infinity(), 1, 1)};
  const EnclosingSphere s = SmallestEnclosingSphere(std::span<const Eigen::Vector3f>(pts));
  EXPECT_NEAR(s.radius, 2.0, 1e-12);
  EXPECT_LE((s.center - Vec(2, 0, 0)).norm(), 1e-12);
}

TEST(MiniballTest, SolverReuseGivesTheSameBits) {
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-1, 1);
  MiniballSolver solver;
  std::vector<Vec> big, small;
  for (int i = 0; i < 200; ++i) big.emplace_back(u(rng), u(rng), u(rng));
  for (int i = 0; i < 9; ++i) small.emplace_back(u(rng), u(rng), u(rng));
  const EnclosingSphere a = solver.Solve(std::span<const Vec>(small));
  solver.Solve(std::span<const Vec>(big));
  const EnclosingSphere b = solver.Solve(std::span<const Vec>(small));
  EXPECT_EQ(a.center, b.center);
  EXPECT_EQ(a.radius, b.radius);
  const EnclosingSphere c = SmallestEnclosingSphere(std::span<const Vec>(big));
  for (const Vec& p : big) EXPECT_LE((p - c.center).norm(), c.radius);
  EXPECT_GE(c.support_size, 2);
}

}  // namespace
}  // namespace scanclean
