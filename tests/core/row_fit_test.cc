// The consensus scale's robust row fit: the fixed-size kernel (TryFitRowRobustFast) against the
// generic FitPlane / FitPlaneWeighted path on random rows, and the degenerate rows it must leave
// to the generic path.
#include "server/core/row_fit.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <random>
#include <span>
#include <string>
#include <vector>

#include "gtest/gtest.h"

namespace scanclean::row_fit {
namespace {

using Vec = Eigen::Vector3d;

// Rows of the kinds the classifier sees, relative to the query point p (at the origin).
enum class RowKind { kPlane, kClusterMates, kCrease, kOffSurfaceQuery, kSphere };

struct Row {
  std::vector<Vec> local;
  float magnitude = 1.0f;
  double extent = 1.0;  // largest distance of a row point from p
};

// `n` neighbours in a disk of radius `spacing` * 2.3 around p on a random plane (or the unit
// sphere), Gaussian noise of `noise` * spacing along the normal, at a far-away position of
// magnitude `offset`.
Row MakeRow(std::mt19937_64& rng, RowKind kind, int n, double spacing, double noise,
            double offset) {
  std::normal_distribution<double> gauss(0.0, 1.0);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const Vec normal = Vec(gauss(rng), gauss(rng), gauss(rng)).normalized();
  const Vec e1 = normal.unitOrthogonal();
  const Vec e2 = normal.cross(e1);
  const double radius = 2.3 * spacing;
  const double sigma = noise * spacing;
  auto disk = [&] {
    const double r = radius * std::sqrt(u(rng)), t = 2.0 * M_PI * u(rng);
    return Vec(r * std::cos(t), r * std::sin(t), 0.0);
  };
  const Vec p_noise = sigma * gauss(rng) * normal;
  std::vector<Vec> world;
  for (int j = 0; j < n; ++j) {
    const Vec a = disk();
    Vec q = a[0] * e1 + a[1] * e2 + sigma * gauss(rng) * normal;
    if (kind == RowKind::kCrease && a[0] > 0.3 * radius) {
      // A second face folded by 90 degrees along the line a[0] = 0.3 radius.
      q = 0.3 * radius * e1 + a[1] * e2 + (a[0] - 0.3 * radius) * normal + sigma * gauss(rng) * e1;
    }
    if (kind == RowKind::kSphere) {
      // The unit sphere through p with outward normal `normal`: q lifted onto it.
      const Vec centre = -normal;
      q = centre + (q - centre).normalized() * (1.0 + sigma * gauss(rng));
    }
    world.push_back(q);
  }
  if (kind == RowKind::kClusterMates) {
    const int mates = 1 + static_cast<int>(u(rng) * 3.0);
    for (int m = 0; m < mates && m < n; ++m) {
      world[static_cast<std::size_t>(m)] =
          disk()[0] * 0.3 * e1 + (4.0 + 6.0 * u(rng)) * std::max(sigma, 0.1 * spacing) * normal;
    }
  }
  Vec p = p_noise;
  if (kind == RowKind::kOffSurfaceQuery) p += (3.0 + 20.0 * u(rng)) * spacing * normal;
  Row row;
  const Vec origin = Vec::Constant(offset);
  float magnitude = static_cast<float>((origin + p).cwiseAbs().maxCoeff());
  for (const Vec& q : world) {
    row.local.push_back(q - p);
    magnitude = std::max(magnitude, static_cast<float>((origin + q).cwiseAbs().maxCoeff()));
  }
  row.magnitude = magnitude;
  row.extent = 0.0;
  for (const Vec& q : row.local) row.extent = std::max(row.extent, q.norm());
  return row;
}

// Largest differences of the fast fit from the generic one, relative to the row's extent.
struct Divergence {
  double d = 0.0, noise = 0.0, normal = 0.0, centroid = 0.0;
  double normal_sum = 0.0;  // for the mean
  int taken = 0, rows = 0;
};

std::string Sci(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.3g", x);
  return buf;
}

void Compare(const Row& row, Divergence* div) {
  const std::span<const Vec> local(row.local);
  const RobustRowFit generic = FitRowRobustGeneric(local, row.magnitude);
  RobustRowFit fast;
  ++div->rows;
  const bool taken = TryFitRowRobustFast(local, row.magnitude, &fast);
  const RobustRowFit dispatched = FitRowRobust(local, row.magnitude);
  if (!taken) {
    // Declined: the dispatcher answers with the generic path, bit for bit.
    EXPECT_EQ(dispatched.d, generic.d);
    EXPECT_EQ(dispatched.noise, generic.noise);
    EXPECT_EQ(dispatched.hull.dimension, generic.hull.dimension);
    return;
  }
  ++div->taken;
  EXPECT_EQ(dispatched.d, fast.d);
  EXPECT_EQ(dispatched.noise, fast.noise);
  ASSERT_EQ(fast.hull.dimension, 2);
  ASSERT_EQ(generic.hull.dimension, 2);
  const double e = row.extent;
  div->d = std::max(div->d, std::abs(fast.d - generic.d) / e);
  div->noise = std::max(div->noise, std::abs(fast.noise - generic.noise) / e);
  div->normal = std::max(div->normal, (fast.hull.axis - generic.hull.axis).norm());
  div->normal_sum += (fast.hull.axis - generic.hull.axis).norm();
  div->centroid = std::max(div->centroid, (fast.hull.centroid - generic.hull.centroid).norm() / e);
}

TEST(RowFitTest, FastPathAgreesWithTheGenericPathOnRandomRows) {
  std::mt19937_64 rng(20240611);
  const RowKind kinds[] = {RowKind::kPlane, RowKind::kClusterMates, RowKind::kCrease,
                           RowKind::kOffSurfaceQuery, RowKind::kSphere};
  const char* names[] = {"plane", "cluster_mates", "crease", "off_surface_query", "sphere"};
  for (int k = 0; k < 5; ++k) {
    Divergence div;
    for (int n : {4, 6, 11, 16, 17, 24, 32}) {
      for (double noise : {1e-3, 0.05, 0.3, 0.6}) {
        for (double spacing : {1e-3, 0.05, 20.0}) {
          for (int i = 0; i < 40; ++i) {
            const double offset = spacing < 1.0 ? 1.0 : 1000.0;
            Compare(MakeRow(rng, kinds[k], n, spacing, noise, offset), &div);
          }
        }
      }
    }
    SCOPED_TRACE(names[k]);
    const std::string name = names[k];
    RecordProperty(name + "_taken", std::to_string(div.taken) + "/" + std::to_string(div.rows));
    RecordProperty(name + "_max_d", Sci(div.d));
    RecordProperty(name + "_max_noise", Sci(div.noise));
    RecordProperty(name + "_max_normal", Sci(div.normal));
    RecordProperty(name + "_max_centroid", Sci(div.centroid));
    RecordProperty(name + "_mean_normal", Sci(div.normal_sum / std::max(div.taken, 1)));
    // Every kind is taken almost always.
    EXPECT_GT(div.taken, div.rows * 99 / 100) << div.taken << " of " << div.rows;
    // Rounding of the iterated biweight: on the worst of these rows (4 points) a relative
    // change of one ulp in the input moves the generic path's own result by about 1e-10.
    EXPECT_LT(div.d, 1e-9);
    EXPECT_LT(div.noise, 1e-9);
    EXPECT_LT(div.normal, 1e-9);
    EXPECT_LT(div.centroid, 1e-9);
  }
}

// FitRowRobust on a row the fast path must decline: the generic answer, bit for bit.
void ExpectGeneric(const std::vector<Vec>& local, float magnitude, int dimension) {
  RobustRowFit fast;
  EXPECT_FALSE(TryFitRowRobustFast(local, magnitude, &fast));
  const RobustRowFit generic = FitRowRobustGeneric(local, magnitude);
  const RobustRowFit fit = FitRowRobust(local, magnitude);
  EXPECT_EQ(generic.hull.dimension, dimension);
  EXPECT_EQ(fit.hull.dimension, generic.hull.dimension);
  EXPECT_EQ(fit.d, generic.d);
  EXPECT_EQ(fit.noise, generic.noise);
  EXPECT_EQ(fit.hull.centroid, generic.hull.centroid);
  EXPECT_EQ(fit.hull.axis, generic.hull.axis);
}

TEST(RowFitTest, DegenerateRowsKeepTheGenericAnswer) {
  const float m = 2.0f;
  ExpectGeneric({}, m, -1);
  ExpectGeneric({Vec(0.1, 0.2, 0.3)}, m, 0);
  ExpectGeneric({Vec(0.1, 0.2, 0.3), Vec(0.4, -0.1, 0.2)}, m, 1);
  ExpectGeneric({Vec(0, 0, 1), Vec(0, 0, 2), Vec(0, 0, 3)}, m, 1);    // collinear three
  ExpectGeneric(std::vector<Vec>(16, Vec(0.25, -0.5, 0.125)), m, 0);  // coincident
  ExpectGeneric(std::vector<Vec>(5, Vec::Zero()), m, 0);              // all at p
  std::vector<Vec> line, two, nan_row, long_row;
  for (int j = 0; j < 16; ++j) line.push_back(Vec(1, 2, -1) * (0.01 * j - 0.05));
  ExpectGeneric(line, m, 1);  // collinear 16
  for (int j = 0; j < 16; ++j) two.push_back(j % 2 ? Vec(0.1, 0, 0) : Vec(0, 0.2, 0.1));
  ExpectGeneric(two, m, 1);  // two positions
  for (int j = 0; j < 16; ++j) nan_row.push_back(Vec(0.01 * j, 0.02 * (j % 4), 0.001 * j * j));
  nan_row[5] = Vec(std::numeric_limits<double>::quiet_NaN(), 0, 0);
  ExpectGeneric(nan_row, m, 2);  // non-finite
  nan_row[5] = Vec(0, std::numeric_limits<double>::infinity(), 0);
  ExpectGeneric(nan_row, m, 2);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int j = 0; j < 48; ++j) long_row.push_back(Vec(u(rng), u(rng), 0.01 * u(rng)));
  ExpectGeneric(long_row, m, 2);  // longer than 32
  // A nearly collinear strip (middle eigenvalue below the fast path's margin, above the
  // generic solver's): the generic path's plane.
  std::vector<Vec> strip;
  for (int j = 0; j < 16; ++j) strip.push_back(Vec(0.1 * j, 1e-4 * u(rng), 1e-6 * u(rng)));
  ExpectGeneric(strip, 1.0f, 2);
}

TEST(RowFitTest, APassThatTurnsCollinearLeavesTheRowToTheGenericPath) {
  // 12 points on the x axis and 4 off it, symmetric about it: the least-squares plane is
  // z = 0 through the line, the four are 0.5 off it and every other residual is 0, so the
  // biweight gives the four weight 0 and the refit would be the line: the generic path keeps
  // the first plane, and the fast path must not answer with a plane of its own.
  std::vector<Vec> row;
  for (int j = 0; j < 12; ++j) row.push_back(Vec(0.1 * (j - 5.5), 0.0, 0.0));
  for (double y : {1.0, -1.0}) {
    for (double z : {0.5, -0.5}) row.push_back(Vec(0.0, y, z));
  }
  ExpectGeneric(row, 1.0f, 2);
  EXPECT_NEAR(FitRowRobust(row, 1.0f).hull.axis.cwiseAbs().z(), 1.0, 1e-15);
}

TEST(RowFitTest, ARepeatedSmallestEigenvalueLeavesTheRowToTheGenericPath) {
  // A line and three points at 120 degrees about it: the two smaller eigenvalues are equal,
  // so the normal is not determined and the generic solver's choice is kept.
  std::vector<Vec> row;
  for (int j = 0; j < 13; ++j) row.push_back(Vec(0.1 * (j - 6), 0.0, 0.0));
  for (int i = 0; i < 3; ++i) {
    const double t = 2.0 * M_PI * i / 3.0;
    row.push_back(Vec(0.0, std::cos(t), std::sin(t)));
  }
  ExpectGeneric(row, 1.0f, 2);
}

TEST(RowFitTest, ExactlyPlanarRowsAndDuplicatesMatch) {
  // A grid in the plane z = 0.5 (every residual rounding, so counted as 0), with each point
  // twice: the fast path takes it and agrees with the generic one.
  std::vector<Vec> row;
  for (int j = 0; j < 8; ++j) {
    const Vec q(0.01 * (j % 4) - 0.015, 0.01 * (j / 4) - 0.005, 0.5);
    row.push_back(q);
    row.push_back(q);
  }
  RobustRowFit fast;
  ASSERT_TRUE(TryFitRowRobustFast(row, 1.0f, &fast));
  const RobustRowFit generic = FitRowRobustGeneric(row, 1.0f);
  EXPECT_EQ(generic.hull.dimension, 2);
  EXPECT_EQ(fast.noise, 0.0);
  EXPECT_EQ(generic.noise, 0.0);
  EXPECT_NEAR(fast.d, generic.d, 1e-15);
  EXPECT_NEAR(fast.d, 0.5, 1e-15);
  EXPECT_NEAR((fast.hull.axis - generic.hull.axis).norm(), 0.0, 1e-15);
  EXPECT_EQ(fast.hull.axis, Vec::UnitZ());
  EXPECT_NEAR((fast.hull.centroid - generic.hull.centroid).norm(), 0.0, 1e-15);
  // Three points: a plane through them.
  const std::vector<Vec> three = {Vec(0.1, 0, 0), Vec(0, 0.1, 0), Vec(0, 0, 0.1)};
  ASSERT_TRUE(TryFitRowRobustFast(three, 1.0f, &fast));
  EXPECT_NEAR(fast.d, FitRowRobustGeneric(three, 1.0f).d, 1e-15);
  EXPECT_NEAR(fast.d, 0.1 / std::sqrt(3.0), 1e-15);
}

// FitRowsRobust gives FitRowRobust's answer bit for bit, row by row, whichever rows share a
// batch and at every width the processor has: random rows of every kind and length mixed with
// degenerate ones (which the vector kernel declines lane by lane), in several batch sizes.
TEST(RowFitTest, BatchedRowsGiveTheSingleRowAnswersBitForBit) {
  std::mt19937_64 rng(99);
  const RowKind kinds[] = {RowKind::kPlane, RowKind::kClusterMates, RowKind::kCrease,
                           RowKind::kOffSurfaceQuery, RowKind::kSphere};
  std::vector<Row> rows;
  for (int i = 0; i < 1200; ++i) {
    const int n = 1 + static_cast<int>(rng() % 20);
    const double spacing = (i % 3 == 0) ? 1e-3 : (i % 3 == 1) ? 0.05 : 20.0;
    const double noise = (i % 4 == 0) ? 1e-3 : (i % 4 == 1) ? 0.05 : (i % 4 == 2) ? 0.3 : 0.6;
    rows.push_back(MakeRow(rng, kinds[i % 5], n, spacing, noise, spacing < 1.0 ? 1.0 : 1000.0));
  }
  Row line, coincident, nan_row, empty;
  for (int j = 0; j < 16; ++j) line.local.push_back(Vec(1, 2, -1) * (0.01 * j - 0.05));
  coincident.local.assign(16, Vec(0.25, -0.5, 0.125));
  for (int j = 0; j < 16; ++j) {
    nan_row.local.push_back(Vec(0.01 * j, 0.02 * (j % 4), 0.001 * j * j));
  }
  nan_row.local[5] = Vec(std::numeric_limits<double>::quiet_NaN(), 0, 0);
  for (int i = 0; i < 1200; i += 97) {
    rows.insert(rows.begin() + i, {line, coincident, nan_row, empty});
  }
  std::vector<std::span<const Vec>> spans;
  std::vector<float> magnitudes;
  for (const Row& row : rows) {
    spans.emplace_back(row.local);
    magnitudes.push_back(row.magnitude);
  }
  auto expect_same = [&](std::size_t begin, std::size_t end) {
    SCOPED_TRACE(::testing::Message() << RowFitLanes() << " lanes");
    std::vector<RobustRowFit> out(end - begin);
    FitRowsRobust(std::span(spans).subspan(begin, end - begin),
                  std::span(magnitudes).subspan(begin, end - begin), out);
    for (std::size_t i = begin; i < end; ++i) {
      const RobustRowFit one = FitRowRobust(spans[i], magnitudes[i]);
      const RobustRowFit& batched = out[i - begin];
      ASSERT_EQ(batched.hull.dimension, one.hull.dimension) << i;
      EXPECT_EQ(batched.d, one.d) << i;
      EXPECT_EQ(batched.noise, one.noise) << i;
      EXPECT_EQ(batched.hull.centroid, one.hull.centroid) << i;
      EXPECT_EQ(batched.hull.axis, one.hull.axis) << i;
    }
  };
  const std::size_t widest = RowFitLanes();
  for (std::size_t lanes : {std::size_t{8}, std::size_t{4}, std::size_t{1}}) {
    SetRowFitLanesForTesting(lanes);
    if (RowFitLanes() != lanes) continue;  // not on this processor
    expect_same(0, spans.size());
    for (std::size_t size : {1, 2, 3, 5, 7, 9}) {
      for (std::size_t begin = 0; begin + size <= 200; begin += size) {
        expect_same(begin, begin + size);
      }
    }
  }
  SetRowFitLanesForTesting(widest);
  EXPECT_EQ(RowFitLanes(), widest);
}

TEST(RowFitTest, MedianInPlace) {
  std::vector<double> v = {5, 1, 4, 2, 3};
  EXPECT_EQ(MedianInPlace(v), 3.0);
  v = {4, 1, 3, 2};
  EXPECT_EQ(MedianInPlace(v), 2.5);
  std::vector<double> empty;
  EXPECT_EQ(MedianInPlace(empty), 0.0);
  std::mt19937_64 rng(9);
  std::uniform_real_distribution<double> u(0, 1);
  for (int n = 1; n <= 40; ++n) {
    std::vector<double> w(static_cast<std::size_t>(n));
    for (double& x : w) x = u(rng);
    std::vector<double> s = w;
    std::sort(s.begin(), s.end());
    const double expected = n % 2 ? s[n / 2] : 0.5 * (s[n / 2] + s[n / 2 - 1]);
    EXPECT_EQ(MedianInPlace(w), expected) << n;
  }
}

}  // namespace
}  // namespace scanclean::row_fit
