#include "server/volume/hole_detection.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>
#include <vector>

namespace scanclean {
namespace {

// Uniform random samples on the square [-1, 1]^2 (z = 0) with mean spacing `spacing`, minus the
// discs (centre x, y, radius) in `holes`.
std::vector<Eigen::Vector3f> Square(double spacing, const std::vector<Eigen::Vector3d>& holes,
                                    std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  const int n = static_cast<int>(4.0 / (spacing * spacing));
  std::vector<Eigen::Vector3f> out;
  for (int i = 0; i < n; ++i) {
    const double x = u(rng), y = u(rng);
    bool cut = false;
    for (const Eigen::Vector3d& h : holes) cut = cut || std::hypot(x - h.x(), y - h.y()) < h.z();
    if (!cut) out.emplace_back(x, y, 0.0f);
  }
  return out;
}

// Uniform random samples on the unit sphere minus caps (axis, geodesic radius).
std::vector<Eigen::Vector3f> Sphere(int n,
                                    const std::vector<std::pair<Eigen::Vector3d, double>>& caps,
                                    std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g(0.0, 1.0);
  std::vector<Eigen::Vector3f> out;
  for (int i = 0; i < n; ++i) {
    Eigen::Vector3d d(g(rng), g(rng), g(rng));
    d.normalize();
    bool cut = false;
    for (const auto& [axis, r] : caps)
      cut = cut || std::acos(std::clamp(d.dot(axis.normalized()), -1.0, 1.0)) < r;
    if (!cut) out.push_back(d.cast<float>());
  }
  return out;
}

HoleDetectionOptions Options(double spacing) {
  HoleDetectionOptions o;
  o.voxel = static_cast<float>(2.0 * spacing);
  o.threads = 1;
  return o;
}

std::vector<DetectedRim> Holes(const std::vector<DetectedRim>& rims) {
  std::vector<DetectedRim> out;
  for (const DetectedRim& r : rims) {
    if (r.hole) out.push_back(r);
  }
  return out;
}

TEST(HoleDetectionTest, FindsADiscHoleAndNotTheOuterBorder) {
  const double spacing = 0.01;
  const std::vector<Eigen::Vector3f> pts = Square(spacing, {{0.2, -0.1, 0.12}}, 5);
  HoleDetectionReport report;
  absl::StatusOr<std::vector<DetectedRim>> rims =
      DetectRims(pts, {}, Options(spacing), nullptr, &report);
  ASSERT_TRUE(rims.ok()) << rims.status();
  const std::vector<DetectedRim> holes = Holes(*rims);
  ASSERT_EQ(holes.size(), 1u);
  EXPECT_NEAR(holes[0].center.x(), 0.2, 2 * spacing);
  EXPECT_NEAR(holes[0].center.y(), -0.1, 2 * spacing);
  EXPECT_NEAR(holes[0].radius, 0.12, 3 * spacing);
  EXPECT_GT(std::abs(holes[0].normal.z()), 0.95f);
  EXPECT_GT(holes[0].inwardness, 0.5);
  // The square's border is found as a rim too, but its open side faces away from its centre.
  bool border = false;
  for (const DetectedRim& r : *rims) {
    if (r.radius > 1.0f) {
      border = true;
      EXPECT_FALSE(r.hole);
      EXPECT_LT(r.inwardness, 0.0);
    }
  }
  EXPECT_TRUE(border);
  EXPECT_GT(report.occupied_voxels, 5000u);
}

TEST(HoleDetectionTest, CompleteSphereHasNoHoles) {
  const std::vector<Eigen::Vector3f> pts = Sphere(40000, {}, 11);
  const double spacing = std::sqrt(4 * std::numbers::pi / 40000);
  absl::StatusOr<std::vector<DetectedRim>> rims = DetectRims(pts, {}, Options(spacing));
  ASSERT_TRUE(rims.ok());
  EXPECT_TRUE(Holes(*rims).empty());
}

TEST(HoleDetectionTest, FindsEveryCapOfASphereWithAndWithoutNormals) {
  const std::vector<std::pair<Eigen::Vector3d, double>> caps = {
      {{0, 0, 1}, 0.15}, {{1, 0, 0}, 0.3}, {{-0.5, -0.8, -0.3}, 0.5}};
  const std::vector<Eigen::Vector3f> pts = Sphere(40000, caps, 12);
  const double spacing = std::sqrt(4 * std::numbers::pi / 40000);
  std::vector<Eigen::Vector3f> normals;
  for (const Eigen::Vector3f& p : pts) normals.push_back(p);
  for (bool with_normals : {false, true}) {
    absl::StatusOr<std::vector<DetectedRim>> rims =
        DetectRims(pts,
                   with_normals ? std::span<const Eigen::Vector3f>(normals)
                                : std::span<const Eigen::Vector3f>(),
                   Options(spacing));
    ASSERT_TRUE(rims.ok());
    const std::vector<DetectedRim> holes = Holes(*rims);
    ASSERT_EQ(holes.size(), caps.size());
    for (const auto& [axis, r] : caps) {
      int matched = 0;
      for (const DetectedRim& h : holes) {
        const Eigen::Vector3d c = h.center.cast<double>();
        if ((c.normalized() - axis.normalized()).norm() < 0.1) {
          ++matched;
          EXPECT_NEAR(h.radius, std::sin(r), 3 * spacing);
          EXPECT_GT(std::abs(h.normal.cast<double>().dot(axis.normalized())), 0.95);
        }
      }
      EXPECT_EQ(matched, 1) << axis.transpose();
    }
  }
}

TEST(HoleDetectionTest, SameRimsForAnyThreadCount) {
  const std::vector<Eigen::Vector3f> pts = Sphere(20000, {{{0, 1, 0}, 0.3}}, 13);
  HoleDetectionOptions o = Options(0.025);
  absl::StatusOr<std::vector<DetectedRim>> one = DetectRims(pts, {}, o);
  o.threads = 2;
  absl::StatusOr<std::vector<DetectedRim>> two = DetectRims(pts, {}, o);
  ASSERT_TRUE(one.ok() && two.ok());
  ASSERT_EQ(one->size(), two->size());
  for (std::size_t i = 0; i < one->size(); ++i) {
    EXPECT_EQ((*one)[i].points, (*two)[i].points);
    EXPECT_EQ((*one)[i].hole, (*two)[i].hole);
  }
}

TEST(HoleDetectionTest, EdgeCasesAndInvalidOptions) {
  absl::StatusOr<std::vector<DetectedRim>> none = DetectRims({}, {}, Options(0.1));
  ASSERT_TRUE(none.ok());
  EXPECT_TRUE(none->empty());
  const std::vector<Eigen::Vector3f> one = {Eigen::Vector3f(1, 2, 3)};
  absl::StatusOr<std::vector<DetectedRim>> single = DetectRims(one, {}, Options(0.1));
  ASSERT_TRUE(single.ok());
  EXPECT_TRUE(Holes(*single).empty());
  const std::vector<Eigen::Vector3f> nan = {Eigen::Vector3f(NAN, 0, 0), Eigen::Vector3f(0, 0, 0)};
  EXPECT_TRUE(DetectRims(nan, {}, Options(0.1)).ok());
  HoleDetectionOptions bad = Options(0.1);
  bad.voxel = 0.0f;
  EXPECT_EQ(DetectRims(one, {}, bad).status().code(), absl::StatusCode::kInvalidArgument);
  bad = Options(0.1);
  bad.reach = 9;
  EXPECT_EQ(DetectRims(one, {}, bad).status().code(), absl::StatusCode::kInvalidArgument);
  const std::vector<Eigen::Vector3f> normals(3);
  EXPECT_EQ(DetectRims(one, normals, Options(0.1)).status().code(),
            absl::StatusCode::kInvalidArgument);
  Interrupter cancelled;
  cancelled.Cancel();
  EXPECT_EQ(DetectRims(one, {}, Options(0.1), &cancelled).status().code(),
            absl::StatusCode::kCancelled);
}

}  // namespace
}  // namespace scanclean
