#include "server/core/boundary.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

namespace scanclean {

float FrontDepth(const Eigen::Vector3f& p, const Eigen::Vector3f& normal,
                 std::span<const Eigen::Vector3f> q, std::vector<float>* angles) {
  if (q.size() < 2) return std::numeric_limits<float>::infinity();
  const Eigen::Vector3f n =
      normal.squaredNorm() > 0.0f ? Eigen::Vector3f(normal.normalized()) : Eigen::Vector3f::UnitZ();
  const Eigen::Vector3f t1 = n.unitOrthogonal();
  const Eigen::Vector3f t2 = n.cross(t1);
  angles->clear();
  for (const Eigen::Vector3f& x : q) {
    const Eigen::Vector3f d = x - p;
    angles->push_back(std::atan2(d.dot(t2), d.dot(t1)));
  }
  std::sort(angles->begin(), angles->end());
  constexpr float kTwoPi = 2.0f * std::numbers::pi_v<float>;
  float gap = angles->front() + kTwoPi - angles->back();
  float start = angles->back();
  for (std::size_t a = 1; a < angles->size(); ++a) {
    if ((*angles)[a] - (*angles)[a - 1] > gap) {
      gap = (*angles)[a] - (*angles)[a - 1];
      start = (*angles)[a - 1];
    }
  }
  if (gap < std::numbers::pi_v<float>) return -std::numeric_limits<float>::infinity();
  const float mid = start + 0.5f * gap;
  const Eigen::Vector3f u = std::cos(mid) * t1 + std::sin(mid) * t2;
  float depth = std::numeric_limits<float>::infinity();
  for (const Eigen::Vector3f& x : q) depth = std::min(depth, -(x - p).dot(u));
  return depth;
}

}  // namespace scanclean
