// Shared fixtures for the file format tests: synthetic clouds and byte helpers.
#ifndef SCANCLEAN_TESTS_CORE_IO_IO_TEST_UTIL_H_
#define SCANCLEAN_TESTS_CORE_IO_IO_TEST_UTIL_H_

#include <gtest/gtest.h>

#include <cstdint>
#include <cstring>
#include <filesystem>
#include <random>
#include <span>
#include <string>
#include <string_view>

#include "server/core/io/point_file.h"
#include "server/core/point_set.h"
#include "tests/temp_dir.h"

namespace scanclean::testing_io {

inline std::span<const std::uint8_t> Bytes(std::string_view s) {
  return {reinterpret_cast<const std::uint8_t*>(s.data()), s.size()};
}

template <typename T>
void Put(std::string* out, T value) {
  char buf[sizeof(T)];
  std::memcpy(buf, &value, sizeof(T));
  out->append(buf, sizeof(T));
}

template <typename T>
void PutBigEndian(std::string* out, T value) {
  char buf[sizeof(T)];
  std::memcpy(buf, &value, sizeof(T));
  for (std::size_t i = 0; i < sizeof(T); ++i) out->push_back(buf[sizeof(T) - 1 - i]);
}

struct CloudOptions {
  std::size_t points = 200;
  bool normals = true;
  bool colors = true;
  bool radii = false;
  bool attributes = true;
  Eigen::Vector3d origin = Eigen::Vector3d::Zero();
  unsigned seed = 7;
};

// A random cloud in [-1, 1]^3 (local) with optional columns and one attribute of each kind.
inline PointSet MakeCloud(const CloudOptions& o = {}) {
  std::mt19937 rng(o.seed);
  std::uniform_real_distribution<float> unit(-1.0f, 1.0f);
  std::uniform_int_distribution<int> byte(0, 255);
  PointSet set(o.origin);
  if (o.normals) set.EnableNormals();
  if (o.colors) set.EnableColors();
  if (o.radii) set.EnableRadii();
  if (o.attributes) {
    EXPECT_TRUE(set.AddAttribute({"intensity", ScalarType::kUInt16}).ok());
    EXPECT_TRUE(set.AddAttribute({"confidence", ScalarType::kFloat32}).ok());
    EXPECT_TRUE(set.AddAttribute({"label", ScalarType::kInt8}).ok());
    EXPECT_TRUE(set.AddAttribute({"time", ScalarType::kFloat64}).ok());
    EXPECT_TRUE(set.AddAttribute({"segment", ScalarType::kInt32}).ok());
  }
  for (std::size_t i = 0; i < o.points; ++i) {
    const Slot s = set.Add(Eigen::Vector3f(unit(rng), unit(rng), unit(rng)));
    if (o.normals)
      set.mutable_normals()[s] = Eigen::Vector3f(unit(rng), unit(rng), unit(rng)).normalized();
    if (o.colors) {
      set.mutable_colors()[s] =
          Rgba{static_cast<std::uint8_t>(byte(rng)), static_cast<std::uint8_t>(byte(rng)),
               static_cast<std::uint8_t>(byte(rng)), 255};
    }
    if (o.radii) set.mutable_radii()[s] = 0.01f + 0.001f * static_cast<float>(i % 17);
    if (o.attributes) {
      set.mutable_attribute(0)[s] = static_cast<double>((i * 977) % 65536);
      set.mutable_attribute(1)[s] = static_cast<double>(unit(rng));
      set.mutable_attribute(2)[s] = static_cast<double>(static_cast<int>(i % 256) - 128);
      set.mutable_attribute(3)[s] = 1.0e9 + 0.123456789 * static_cast<double>(i);
      set.mutable_attribute(4)[s] = -1000000.0 + 37.0 * static_cast<double>(i);
    }
  }
  return set;
}

// Compares two sets in the world frame, point by point in slot order.
inline void ExpectSameCloud(const PointSet& a, const PointSet& b, double position_tolerance,
                            bool compare_attribute_types = true) {
  ASSERT_EQ(a.size(), b.size());
  ASSERT_EQ(a.has_normals(), b.has_normals());
  ASSERT_EQ(a.has_colors(), b.has_colors());
  ASSERT_EQ(a.has_radii(), b.has_radii());
  ASSERT_EQ(a.attributes().size(), b.attributes().size());
  for (std::size_t k = 0; k < a.attributes().size(); ++k) {
    EXPECT_EQ(a.attributes()[k].name, b.attributes()[k].name);
    if (compare_attribute_types) {
      EXPECT_EQ(a.attributes()[k].type, b.attributes()[k].type);
    }
  }
  for (Slot s = 0; s < a.size(); ++s) {
    const Eigen::Vector3d wa = a.ToWorld(a.positions()[s]);
    const Eigen::Vector3d wb = b.ToWorld(b.positions()[s]);
    ASSERT_LE((wa - wb).cwiseAbs().maxCoeff(), position_tolerance) << "point " << s;
    if (a.has_normals()) {
      ASSERT_EQ(a.normals()[s], b.normals()[s]) << "point " << s;
    }
    if (a.has_colors()) {
      ASSERT_EQ(a.colors()[s], b.colors()[s]) << "point " << s;
    }
    if (a.has_radii()) {
      ASSERT_EQ(a.radii()[s], b.radii()[s]) << "point " << s;
    }
    for (std::size_t k = 0; k < a.attributes().size(); ++k) {
      ASSERT_EQ(a.attribute(static_cast<int>(k))[s], b.attribute(static_cast<int>(k))[s])
          << a.attributes()[k].name << " of point " << s;
    }
  }
}

// A fresh, empty directory in this process's own temp dir.
inline std::filesystem::path TempDir(const std::string& name) {
  return ::scanclean::testing::FreshTempDir(name);
}

// True when the status is an error whose message contains all of `parts`.
inline ::testing::AssertionResult ErrorMentions(const absl::Status& status, absl::StatusCode code,
                                                std::initializer_list<std::string_view> parts) {
  if (status.ok()) return ::testing::AssertionFailure() << "expected an error, got OK";
  if (status.code() != code) return ::testing::AssertionFailure() << "wrong code: " << status;
  const std::string message(status.message());
  for (std::string_view part : parts) {
    if (message.find(part) == std::string::npos) {
      return ::testing::AssertionFailure() << "message lacks '" << part << "': " << message;
    }
  }
  return ::testing::AssertionSuccess();
}

}  // namespace scanclean::testing_io

#endif  // SCANCLEAN_TESTS_CORE_IO_IO_TEST_UTIL_H_
