#include "server/core/boundary.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <numbers>
#include <vector>

namespace scanclean {
namespace {

// A ring of `n` points of radius `radius` around `centre` in the plane z = centre.z, from
// angle `from` to `to` (radians).
std::vector<Eigen::Vector3f> Arc(const Eigen::Vector3f& centre, float radius, int n, float from,
                                 float to) {
  std::vector<Eigen::Vector3f> q;
  for (int i = 0; i < n; ++i) {
    const float a = from + (to - from) * static_cast<float>(i) / static_cast<float>(n - 1);
    q.push_back(centre + radius * Eigen::Vector3f(std::cos(a), std::sin(a), 0.0f));
  }
  return q;
}

TEST(FrontDepthTest, SurroundedIsMinusInfinity) {
  std::vector<float> angles;
  const float full = 2.0f * std::numbers::pi_v<float>;
  const auto q = Arc(Eigen::Vector3f::Zero(), 1.0f, 12, 0.0f, full * 11.0f / 12.0f);
  EXPECT_EQ(FrontDepth(Eigen::Vector3f::Zero(), Eigen::Vector3f::UnitZ(), q, &angles),
            -std::numeric_limits<float>::infinity());
  // A gap just under 180 degrees still surrounds.
  const auto wide = Arc(Eigen::Vector3f::Zero(), 1.0f, 8, 0.0f, 0.52f * full);
  EXPECT_EQ(FrontDepth(Eigen::Vector3f::Zero(), Eigen::Vector3f::UnitZ(), wide, &angles),
            -std::numeric_limits<float>::infinity());
}

TEST(FrontDepthTest, PastAStraightBorderIsTheDistanceToIt) {
  // Samples on the half plane x <= 0 (a row on the border x = 0 and rows behind it).
  std::vector<Eigen::Vector3f> q;
  for (int row = 0; row < 3; ++row) {
    for (int i = -4; i <= 4; ++i) q.emplace_back(-0.5f * row, 0.5f * i, 0.0f);
  }
  std::vector<float> angles;
  for (float x : {0.1f, 0.3f, 0.8f}) {
    EXPECT_NEAR(FrontDepth(Eigen::Vector3f(x, 0.0f, 0.0f), Eigen::Vector3f::UnitZ(), q, &angles), x,
                1e-5f)
        << x;
  }
  // The tangent plane is the normal's: a point above the plane sees the same.
  EXPECT_NEAR(FrontDepth(Eigen::Vector3f(0.3f, 0.0f, 0.2f), Eigen::Vector3f::UnitZ(), q, &angles),
              0.3f, 1e-5f);
}

TEST(FrontDepthTest, FewerThanTwoNeighboursIsInfinity) {
  std::vector<float> angles;
  const std::vector<Eigen::Vector3f> one = {Eigen::Vector3f(1.0f, 0.0f, 0.0f)};
  EXPECT_EQ(FrontDepth(Eigen::Vector3f::Zero(), Eigen::Vector3f::UnitZ(), one, &angles),
            std::numeric_limits<float>::infinity());
  EXPECT_EQ(FrontDepth(Eigen::Vector3f::Zero(), Eigen::Vector3f::UnitZ(), {}, &angles),
            std::numeric_limits<float>::infinity());
}

}  // namespace
}  // namespace scanclean
