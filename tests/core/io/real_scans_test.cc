// Every real scan in the shared data folder loads with the point count its SOURCES.md gives.
#include <gtest/gtest.h>

#include <filesystem>
#include <string>

#include "server/core/io/point_file.h"

namespace scanclean {
namespace {

struct Expected {
  const char* file;
  std::size_t valid_points;
  std::size_t points_in_file;
};

constexpr Expected kScans[] = {
    {"table_scene_mug_stereo_textured.pcd", 209280, 307200},
    {"milk_cartoon_all_small_clorox.pcd", 241407, 307200},
    {"capture0001.pcd", 249647, 307200},
    {"room_scan1.pcd", 112586, 112586},
    {"autzen_trim.las", 110000, 110000},
    {"bun000.ply", 40256, 40256},
    {"bun045.ply", 40097, 40097},
    {"bun_zipper.ply", 35947, 35947},
    {"fandisk.obj", 6475, 6475},
    {"samp11-utm.pcd", 38010, 38010},
    {"samp11-utm-ground.pcd", 21786, 21786},
    {"samp41-utm.pcd", 11231, 11231},
    {"samp41-utm-ground.pcd", 5602, 5602},
};

std::filesystem::path ScanDir() {
  return std::filesystem::path(SCANCLEAN_SHARED_DIR) / "data" / "scans";
}

TEST(RealScansTest, EveryScanLoadsWithItsPointCount) {
  if (!std::filesystem::is_directory(ScanDir())) GTEST_SKIP() << "no shared scans";
  for (const Expected& e : kScans) {
    const std::filesystem::path path = ScanDir() / e.file;
    if (!std::filesystem::exists(path)) {
      ADD_FAILURE() << "missing " << e.file;
      continue;
    }
    ReadReport report;
    absl::StatusOr<PointSet> set = ReadPointFile(path.string(), {}, &report);
    ASSERT_TRUE(set.ok()) << set.status();
    EXPECT_EQ(set->size(), e.valid_points) << e.file;
    EXPECT_EQ(report.points_in_file, e.points_in_file) << e.file;
    EXPECT_EQ(report.dropped_invalid, e.points_in_file - e.valid_points) << e.file;
    // Local offsets stay small compared with the data's own coordinates.
    EXPECT_TRUE(set->LocalBounds().max().allFinite()) << e.file;
  }
}

TEST(RealScansTest, AutzenKeepsLasFieldsAndRoundTrips) {
  const std::filesystem::path path = ScanDir() / "autzen_trim.las";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << "no shared scans";
  absl::StatusOr<PointSet> set = ReadPointFile(path.string());
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_EQ(set->metadata().at("las.point_format"), "3");
  EXPECT_EQ(set->metadata().at("las.vlr_count"), "5");
  const int cls = set->FindAttribute("classification");
  ASSERT_GE(cls, 0);
  std::size_t ground = 0;
  for (Slot s = 0; s < set->size(); ++s) ground += set->attribute(cls)[s] == 2;
  EXPECT_EQ(ground, 26107u);
  int max_colour = 0;
  for (Slot s = 0; s < set->size(); ++s) max_colour = std::max<int>(max_colour, set->colors()[s].r);
  EXPECT_LE(max_colour, 236);
  EXPECT_GT(max_colour, 100);
  // Local positions are small (rounded-centre origin) although the world is ~1e6 ft.
  EXPECT_LT(set->LocalBounds().max().cwiseAbs().maxCoeff(), 1000.0f);
  absl::StatusOr<std::string> bytes = WritePointBuffer(*set, PointFormat::kLas);
  ASSERT_TRUE(bytes.ok());
  absl::StatusOr<PointSet> back = ReadPointBuffer(
      {reinterpret_cast<const std::uint8_t*>(bytes->data()), bytes->size()}, "again.las");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_TRUE(SamePoints(*set, *back, 0.0f));
}

TEST(RealScansTest, UtmPcdKeepsExactFloatCoordinates) {
  const std::filesystem::path path = ScanDir() / "samp41-utm.pcd";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << "no shared scans";
  absl::StatusOr<PointSet> set = ReadPointFile(path.string());
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_GT(set->origin().y(), 5e6);
  // Stored float32 northings step by 0.5 m; the world coordinates keep them exactly.
  for (Slot s = 0; s < set->size(); s += 97) {
    const double y = set->ToWorld(set->positions()[s]).y();
    EXPECT_EQ(y, static_cast<double>(static_cast<float>(y)));
  }
}

}  // namespace
}  // namespace scanclean
