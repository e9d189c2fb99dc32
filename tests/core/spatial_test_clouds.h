// Point clouds and brute-force oracles shared by the spatial structure tests.
#ifndef SCANCLEAN_TESTS_CORE_SPATIAL_TEST_CLOUDS_H_
#define SCANCLEAN_TESTS_CORE_SPATIAL_TEST_CLOUDS_H_

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "server/core/hash_grid.h"
#include "server/core/point_set.h"

namespace scanclean::testing {

enum class CloudKind { kUniform, kClustered, kDuplicates };

// `n` points in [0, 1]^3: uniform, in five tight Gaussian clusters, or uniform with every
// third point repeated exactly.
inline std::vector<Eigen::Vector3f> MakeCloud(CloudKind kind, int n, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> uni(0.0f, 1.0f);
  std::vector<Eigen::Vector3f> out;
  out.reserve(n);
  switch (kind) {
    case CloudKind::kUniform:
      for (int i = 0; i < n; ++i) out.emplace_back(uni(rng), uni(rng), uni(rng));
      break;
    case CloudKind::kClustered: {
      std::vector<Eigen::Vector3f> centres;
      for (int c = 0; c < 5; ++c) centres.emplace_back(uni(rng), uni(rng), uni(rng));
      std::normal_distribution<float> gauss(0.0f, 0.02f);
      for (int i = 0; i < n; ++i) {
        const Eigen::Vector3f& c = centres[i % 5];
        out.emplace_back(c.x() + gauss(rng), c.y() + gauss(rng), c.z() + gauss(rng));
      }
      break;
    }
    case CloudKind::kDuplicates:
      for (int i = 0; i < n; ++i) {
        if (i % 3 == 2)
          out.push_back(out[i - 1]);
        else
          out.emplace_back(uni(rng), uni(rng), uni(rng));
      }
      break;
  }
  return out;
}

inline PointSet MakeSet(const std::vector<Eigen::Vector3f>& points) {
  PointSet set;
  for (const auto& p : points) set.Add(p);
  return set;
}

// All live points of `set` (except `exclude`) within `radius` of `q`, as sorted distances.
inline std::vector<float> BruteRadius(const PointSet& set, const Eigen::Vector3f& q, float radius,
                                      Slot exclude = kNoSlot) {
  std::vector<float> d;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (!set.is_live(s) || s == exclude) continue;
    const float d2 = SquaredDistance(q, set.positions()[s]);
    if (d2 <= radius * radius) d.push_back(d2);
  }
  std::sort(d.begin(), d.end());
  return d;
}

// Sorted squared distances of the neighbours skip+1..skip+k of `q`.
inline std::vector<float> BruteKnn(const PointSet& set, const Eigen::Vector3f& q, int k,
                                   float max_radius = INFINITY, Slot exclude = kNoSlot,
                                   int skip = 0) {
  std::vector<float> d = BruteRadius(set, q, max_radius, exclude);
  const std::size_t first = std::min<std::size_t>(skip, d.size());
  const std::size_t last = std::min<std::size_t>(first + k, d.size());
  return std::vector<float>(d.begin() + first, d.begin() + last);
}

inline std::vector<float> Dists(const std::vector<Neighbor>& found) {
  std::vector<float> d;
  for (const Neighbor& n : found) d.push_back(n.dist2);
  return d;
}

// Element-wise comparison of two sorted distance lists with a relative tolerance.
inline bool SameDistances(const std::vector<float>& a, const std::vector<float>& b,
                          float tolerance = 1e-6f) {
  if (a.size() != b.size()) return false;
  for (std::size_t i = 0; i < a.size(); ++i) {
    if (std::abs(a[i] - b[i]) > tolerance * std::max(1.0f, std::abs(b[i]))) return false;
  }
  return true;
}

}  // namespace scanclean::testing

#endif  // SCANCLEAN_TESTS_CORE_SPATIAL_TEST_CLOUDS_H_
