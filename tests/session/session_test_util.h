// Fixtures for the session tests.
#ifndef SCANCLEAN_TESTS_SESSION_SESSION_TEST_UTIL_H_
#define SCANCLEAN_TESTS_SESSION_SESSION_TEST_UTIL_H_

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "server/core/edit.h"
#include "server/core/point_set.h"
#include "tests/temp_dir.h"

namespace scanclean::testing {

// n^3 lattice of spacing 0.1 with normals, colours and radii, at a far-away origin.
inline PointSet FullLattice(int n) {
  PointSet set(Eigen::Vector3d(1000.0, -2000.0, 50.0));
  set.EnableNormals();
  set.EnableColors();
  set.EnableRadii();
  for (int x = 0; x < n; ++x) {
    for (int y = 0; y < n; ++y) {
      for (int z = 0; z < n; ++z) {
        const Slot s = set.Add(Eigen::Vector3f(0.1f * x, 0.1f * y, 0.1f * z));
        set.mutable_normals()[s] = Eigen::Vector3f(0, 0, 1);
        set.mutable_colors()[s] = Rgba{static_cast<std::uint8_t>(x), static_cast<std::uint8_t>(y),
                                       static_cast<std::uint8_t>(z), 255};
        set.mutable_radii()[s] = 0.05f;
      }
    }
  }
  return set;
}

// A noisy height field of side x side points with every column and an attribute, added in a
// random order of the grid positions (the worst case for memory locality): id i is in slot i,
// but neighbouring ids are far apart.
inline PointSet ShuffledSurface(int side, unsigned seed) {
  std::mt19937 rng(seed);
  std::vector<int> order(static_cast<std::size_t>(side) * side);
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = static_cast<int>(i);
  std::shuffle(order.begin(), order.end(), rng);
  std::normal_distribution<float> noise(0.0f, 0.002f);
  PointSet set(Eigen::Vector3d(350000.0, 5800000.0, 120.0));
  set.EnableNormals();
  set.EnableColors();
  set.EnableRadii();
  int intensity = -1;
  EXPECT_TRUE(set.AddAttribute({"intensity", ScalarType::kUInt16}, &intensity).ok());
  for (int k : order) {
    const float x = 0.01f * static_cast<float>(k % side);
    const float y = 0.01f * static_cast<float>(k / side);
    const Slot s = set.Add(Eigen::Vector3f(x, y, 0.1f * std::sin(4.0f * x) + noise(rng)));
    set.mutable_normals()[s] = Eigen::Vector3f(0, 0, 1);
    set.mutable_colors()[s] =
        Rgba{static_cast<std::uint8_t>(k), static_cast<std::uint8_t>(k >> 8), 7, 255};
    set.mutable_radii()[s] = 0.001f * static_cast<float>(k % 13);
    set.mutable_attribute(intensity)[s] = static_cast<double>(k);
  }
  return set;
}

// Slot-by-slot equality of two sets (ids, positions and every column), stricter than
// SamePoints, which ignores the slot order.
inline void ExpectIdenticalSlots(const PointSet& a, const PointSet& b) {
  ASSERT_EQ(a.slot_count(), b.slot_count());
  ASSERT_EQ(a.attributes(), b.attributes());
  ASSERT_EQ(a.has_normals(), b.has_normals());
  ASSERT_EQ(a.has_colors(), b.has_colors());
  ASSERT_EQ(a.has_radii(), b.has_radii());
  EXPECT_EQ(a.origin(), b.origin());
  for (Slot s = 0; s < a.slot_count(); ++s) {
    ASSERT_EQ(a.id(s), b.id(s)) << "slot " << s;
    EXPECT_EQ(a.positions()[s], b.positions()[s]) << "slot " << s;
    if (a.has_normals()) {
      EXPECT_EQ(a.normals()[s], b.normals()[s]) << "slot " << s;
    }
    if (a.has_colors()) {
      EXPECT_EQ(a.colors()[s], b.colors()[s]) << "slot " << s;
    }
    if (a.has_radii()) {
      EXPECT_EQ(a.radii()[s], b.radii()[s]) << "slot " << s;
    }
    for (std::size_t i = 0; i < a.attributes().size(); ++i) {
      EXPECT_EQ(a.attribute(static_cast<int>(i))[s], b.attribute(static_cast<int>(i))[s]);
    }
  }
}

// An edit removing `ids`.
inline Edit RemoveEdit(std::vector<PointId> ids) {
  Edit edit;
  edit.removed = std::move(ids);
  return edit;
}

// An edit adding `n` points near `at` with the schema of `schema`.
inline Edit AddEdit(const PointSet& schema, int n, const Eigen::Vector3f& at) {
  Edit edit;
  edit.added = MakeBatchFor(schema, n);
  for (int i = 0; i < n; ++i) {
    edit.added.positions.push_back(at + Eigen::Vector3f(0.001f * i, 0, 0));
    if (schema.has_normals()) edit.added.normals.push_back(Eigen::Vector3f(1, 0, 0));
    if (schema.has_colors()) edit.added.colors.push_back(Rgba{1, 2, 3, 4});
    if (schema.has_radii()) edit.added.radii.push_back(0.01f);
    for (auto& column : edit.added.attributes) column.push_back(i);
  }
  return edit;
}

// An edit moving the points `ids` by `offset` (other attributes kept).
inline Edit MoveEdit(const PointSet& set, const std::vector<PointId>& ids,
                     const Eigen::Vector3f& offset) {
  Edit edit;
  edit.changed = GatherPoints(set, ids);
  for (auto& p : edit.changed.positions) p += offset;
  return edit;
}

// A fresh, empty directory for one test (in this process's own temp dir).
inline std::string TestDir() {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  return FreshTempDir(std::string(info->test_suite_name()) + "_" + info->name()).string();
}

}  // namespace scanclean::testing

#endif  // SCANCLEAN_TESTS_SESSION_SESSION_TEST_UTIL_H_
