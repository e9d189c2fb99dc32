// Fixtures for the session tests.
#ifndef SCANCLEAN_TESTS_SESSION_SESSION_TEST_UTIL_H_
#define SCANCLEAN_TESTS_SESSION_SESSION_TEST_UTIL_H_

#include <filesystem>
#include <random>
#include <string>

#include <gtest/gtest.h>

#include "server/core/edit.h"
#include "server/core/point_set.h"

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

// An edit removing `ids`.
inline Edit RemoveEdit(std::vector<PointId> ids) {
  Edit edit;
  edit.removed = std::move(ids);
  return edit;
}

// An edit adding `n` points near `at` with the full schema of FullLattice.
inline Edit AddEdit(const PointSet& schema, int n, const Eigen::Vector3f& at) {
  Edit edit;
  edit.added = MakeBatchFor(schema, n);
  for (int i = 0; i < n; ++i) {
    edit.added.positions.push_back(at + Eigen::Vector3f(0.001f * i, 0, 0));
    if (schema.has_normals()) edit.added.normals.push_back(Eigen::Vector3f(1, 0, 0));
    if (schema.has_colors()) edit.added.colors.push_back(Rgba{1, 2, 3, 4});
    if (schema.has_radii()) edit.added.radii.push_back(0.01f);
  }
  return edit;
}

// An edit moving the points `ids` by `offset` (other attributes kept).
inline Edit MoveEdit(const PointSet& set, const std::vector<PointId>& ids, const Eigen::Vector3f& offset) {
  Edit edit;
  edit.changed = GatherPoints(set, ids);
  for (auto& p : edit.changed.positions) p += offset;
  return edit;
}

// A fresh, empty directory for one test.
inline std::string TestDir() {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  std::filesystem::path dir = std::filesystem::path(::testing::TempDir()) /
                              (std::string("scanclean_") + info->test_suite_name() + "_" + info->name());
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir.string();
}

}  // namespace scanclean::testing

#endif  // SCANCLEAN_TESTS_SESSION_SESSION_TEST_UTIL_H_
