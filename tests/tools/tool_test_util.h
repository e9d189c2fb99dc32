// Fixtures shared by the tool tests: small point sets, a grid over them, brute-force oracles.
#ifndef SCANCLEAN_TESTS_TOOLS_TOOL_TEST_UTIL_H_
#define SCANCLEAN_TESTS_TOOLS_TOOL_TEST_UTIL_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "server/core/brush.h"
#include "server/core/cell_size.h"
#include "server/core/hash_grid.h"
#include "server/core/point_set.h"
#include "server/core/point_view.h"
#include "server/core/selection.h"

namespace scanclean::testing {

// A point set with the grid and selection a tool needs, owned together.
struct ViewFixture {
  PointSet points;
  HashGrid grid;
  Selection selection;

  explicit ViewFixture(PointSet p, float cell = 0.0f)
      : points(std::move(p)), grid(cell > 0 ? cell : EstimateCellSize(points)) {
    grid.Build(points);
  }
  PointView view() const { return PointView{points, grid, selection}; }
};

// n x n x n lattice with unit spacing at integer coordinates 0..n-1 (ids in x-major order).
inline PointSet Lattice(int n, const Eigen::Vector3d& origin = Eigen::Vector3d::Zero()) {
  PointSet set(origin);
  for (int x = 0; x < n; ++x) {
    for (int y = 0; y < n; ++y) {
      for (int z = 0; z < n; ++z) set.Add(Eigen::Vector3f(x, y, z));
    }
  }
  return set;
}

// `n` points uniform in [-1, 1]^3 (local frame), fixed seed.
inline PointSet RandomCube(int n, std::uint64_t seed, const Eigen::Vector3d& origin) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  PointSet set(origin);
  for (int i = 0; i < n; ++i) set.Add(Eigen::Vector3f(u(rng), u(rng), u(rng)));
  return set;
}

// Independent containment test in world coordinates (double precision), written from the
// brush definition rather than through BrushVolume.
inline bool OracleContains(const Brush& brush, const Eigen::Vector3d& world) {
  const Eigen::Matrix3d r = brush.rotation.normalized().toRotationMatrix();
  const Eigen::Vector3d q = r.transpose() * (world - brush.center);
  if (brush.shape == BrushShape::kBox) {
    for (int i = 0; i < 3; ++i) {
      if (std::abs(q[i]) > brush.half_extents[i]) return false;
    }
    return true;
  }
  double s = 0;
  for (int i = 0; i < 3; ++i) s += (q[i] / brush.half_extents[i]) * (q[i] / brush.half_extents[i]);
  return s <= 1.0;
}

// Ids of live points inside `brush`, by scanning every point.
inline std::vector<PointId> OracleIdsInBrush(const PointSet& set, const Brush& brush) {
  std::vector<PointId> ids;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s) && OracleContains(brush, set.ToWorld(set.positions()[s]))) {
      ids.push_back(set.id(s));
    }
  }
  std::sort(ids.begin(), ids.end());
  return ids;
}

// A random brush of either shape, rotated, around the origin-relative unit cube.
inline Brush RandomBrush(std::mt19937_64& rng, const Eigen::Vector3d& origin) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::uniform_real_distribution<double> size(0.1, 0.8);
  Brush brush;
  brush.shape = rng() % 2 == 0 ? BrushShape::kBox : BrushShape::kEllipsoid;
  brush.center = origin + Eigen::Vector3d(u(rng), u(rng), u(rng)) * 0.8;
  brush.half_extents = Eigen::Vector3d(size(rng), size(rng), size(rng));
  brush.rotation = Eigen::Quaterniond(u(rng), u(rng), u(rng), u(rng)).normalized();
  return brush;
}

}  // namespace scanclean::testing

#endif  // SCANCLEAN_TESTS_TOOLS_TOOL_TEST_UTIL_H_
