#include "server/core/plane_fit.h"

#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "gtest/gtest.h"

namespace scanclean {
namespace {

using Vec = Eigen::Vector3d;

TEST(PlaneFitTest, EmptyAndZeroWeight) {
  PlaneFit fit = FitPlane(std::span<const Vec>());
  EXPECT_EQ(fit.dimension, -1);
  EXPECT_EQ(fit.normal, Vec::UnitZ());
  const std::vector<Vec> pts = {Vec(1, 2, 3), Vec(4, 5, 6)};
  const std::vector<double> zero = {0.0, -1.0};
  fit = FitPlaneWeighted(pts, zero);
  EXPECT_EQ(fit.dimension, -1);
}

TEST(PlaneFitTest, CoincidentPoints) {
  const std::vector<Vec> pts(5, Vec(0.1, 0.2, 0.3));
  const PlaneFit fit = FitPlane(pts);
  EXPECT_EQ(fit.dimension, 0);
  EXPECT_EQ(fit.centroid, Vec(0.1, 0.2, 0.3));
  EXPECT_EQ(fit.normal, Vec::UnitZ());
  EXPECT_DOUBLE_EQ(fit.DistanceToHull(Vec(0.1, 0.2, 1.3)), 1.0);
  EXPECT_EQ(fit.DistanceToHull(Vec(0.1, 0.2, 0.3)), 0.0);
}

TEST(PlaneFitTest, CollinearPointsGiveALineHull) {
  const Vec dir = Vec(1, 1, 0).normalized();
  std::vector<Vec> pts;
  for (int i = 0; i < 6; ++i) pts.push_back(Vec(0, 0, 2) + i * 0.5 * dir);
  const PlaneFit fit = FitPlane(pts);
  EXPECT_EQ(fit.dimension, 1);
  EXPECT_NEAR(std::abs(fit.major_axis.dot(dir)), 1.0, 1e-12);
  EXPECT_NEAR(fit.normal.dot(dir), 0.0, 1e-12);
  EXPECT_NEAR(fit.normal.norm(), 1.0, 1e-12);
  // The axis least aligned with (1,1,0)/sqrt2 is z, so the normal is +z.
  EXPECT_NEAR((fit.normal - Vec::UnitZ()).norm(), 0.0, 1e-12);
  // Off the line by 0.5 in the x-y plane (orthogonal to the line).
  const Vec off = pts[2] + 0.5 * Vec(1, -1, 0).normalized();
  EXPECT_NEAR(fit.DistanceToHull(off), 0.5, 1e-12);
  EXPECT_NEAR(fit.DistanceToHull(pts[4]), 0.0, 1e-12);
}

TEST(PlaneFitTest, AnalyticCheckerboard) {
  // 4x4 grid with heights +-h in a checkerboard: the least-squares plane is z = 0 exactly and
  // every point is h away from it.
  const double h = 0.25;
  std::vector<Vec> pts;
  for (int i = 0; i < 4; ++i) {
    for (int j = 0; j < 4; ++j) pts.emplace_back(i - 1.5, j - 1.5, ((i + j) % 2 ? h : -h));
  }
  const PlaneFit fit = FitPlane(pts);
  EXPECT_EQ(fit.dimension, 2);
  EXPECT_NEAR((fit.normal - Vec::UnitZ()).norm(), 0.0, 1e-12);
  EXPECT_NEAR(fit.centroid.norm(), 0.0, 1e-15);
  EXPECT_NEAR(fit.eigenvalues[0], h * h, 1e-12);
  EXPECT_NEAR(fit.eigenvalues[1], 1.25, 1e-12);
  EXPECT_NEAR(fit.eigenvalues[2], 1.25, 1e-12);
  EXPECT_NEAR(fit.SignedDistance(Vec(0, 0, 1)), 1.0, 1e-12);
}

TEST(PlaneFitTest, RecoversATiltedNoisyPlane) {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-1, 1);
  std::normal_distribution<double> noise(0.0, 1e-3);
  const Vec n = Vec(0.3, -0.4, 0.866).normalized();
  const Vec e1 = n.unitOrthogonal();
  const Vec e2 = n.cross(e1);
  const Vec o(10, -5, 3);
  std::vector<Vec> pts;
  for (int i = 0; i < 500; ++i) pts.push_back(o + u(rng) * e1 + u(rng) * e2 + noise(rng) * n);
  const PlaneFit fit = FitPlane(pts);
  EXPECT_EQ(fit.dimension, 2);
  EXPECT_GT(std::abs(fit.normal.dot(n)), 1.0 - 1e-5);
  EXPECT_NEAR(fit.SignedDistance(o), 0.0, 3e-4);
  EXPECT_NEAR(std::sqrt(fit.eigenvalues[0]), 1e-3, 2e-4);
  // Sign convention: largest component positive.
  int axis = 0;
  for (int i = 1; i < 3; ++i) {
    if (std::abs(fit.normal[i]) > std::abs(fit.normal[axis])) axis = i;
  }
  EXPECT_GT(fit.normal[axis], 0.0);
}

TEST(PlaneFitTest, LeastSquaresOptimalityAgainstPerturbedNormals) {
  // No plane through the centroid with a nearby normal has a smaller sum of squares.
  std::mt19937_64 rng(17);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<Vec> pts;
  for (int i = 0; i < 40; ++i) pts.emplace_back(u(rng), 0.6 * u(rng), 0.2 * u(rng) + 0.1 * u(rng));
  const PlaneFit fit = FitPlane(pts);
  auto sse = [&](const Vec& normal) {
    double s = 0;
    for (const Vec& p : pts) s += std::pow(normal.dot(p - fit.centroid), 2);
    return s;
  };
  const double best = sse(fit.normal);
  EXPECT_NEAR(best / pts.size(), fit.eigenvalues[0], 1e-12);
  for (int t = 0; t < 200; ++t) {
    const Vec other = (fit.normal + 0.05 * Vec(u(rng), u(rng), u(rng))).normalized();
    EXPECT_GE(sse(other), best - 1e-12);
  }
}

TEST(PlaneFitTest, WeightsMatchRepeatedPoints) {
  std::mt19937_64 rng(23);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<Vec> pts, repeated;
  std::vector<double> w;
  for (int i = 0; i < 12; ++i) {
    const Vec p(u(rng), u(rng), 0.3 * u(rng));
    const int copies = 1 + i % 3;
    pts.push_back(p);
    w.push_back(copies);
    for (int c = 0; c < copies; ++c) repeated.push_back(p);
  }
  const PlaneFit a = FitPlaneWeighted(pts, w);
  const PlaneFit b = FitPlane(repeated);
  EXPECT_LE((a.centroid - b.centroid).norm(), 1e-12);
  EXPECT_LE((a.normal - b.normal).norm(), 1e-9);
  EXPECT_NEAR(a.eigenvalues[0], b.eigenvalues[0], 1e-12);
  // Zero, negative and non-finite weights drop their points.
  std::vector<Vec> more = pts;
  std::vector<double> more_w = w;
  more.emplace_back(100, 100, 100);
  more_w.push_back(0.0);
  more.emplace_back(-100, 5, 100);
  more_w.push_back(-2.0);
  more.emplace_back(3, 3, 3);
  more_w.push_back(std::numeric_limits<double>::quiet_NaN());
  const PlaneFit c = FitPlaneWeighted(more, more_w);
  EXPECT_LE((a.centroid - c.centroid).norm(), 1e-12);
  EXPECT_LE((a.normal - c.normal).norm(), 1e-12);
}

TEST(PlaneFitTest, NonFinitePointsAreIgnored) {
  std::vector<Vec> pts = {Vec(0, 0, 0), Vec(1, 0, 0), Vec(0, 1, 0), Vec(std::nan(""), 0, 0),
                          Vec(1, 1, 0)};
  const PlaneFit fit = FitPlane(pts);
  EXPECT_EQ(fit.dimension, 2);
  EXPECT_NEAR((fit.normal - Vec::UnitZ()).norm(), 0.0, 1e-12);
  EXPECT_NEAR((fit.centroid - Vec(0.5, 0.5, 0)).norm(), 0.0, 1e-15);
}

}  // namespace
}  // namespace scanclean
