#include <gtest/gtest.h>

#include <string>

#include "server/core/io/point_file.h"
#include "tests/core/io/io_test_util.h"

namespace scanclean {
namespace {

using testing_io::Bytes;
using testing_io::ErrorMentions;
using testing_io::ExpectSameCloud;
using testing_io::MakeCloud;

absl::StatusOr<PointSet> Read(const std::string& bytes, std::string_view name = "test.xyz",
                              ReadReport* report = nullptr, ReadOptions options = {}) {
  return ReadPointBuffer(Bytes(bytes), name, options, report);
}

TEST(XyzTest, RoundTripWithHeaderKeepsValues) {
  testing_io::CloudOptions o;
  o.radii = true;
  o.origin = Eigen::Vector3d(100000.0, 0.0, 0.0);
  const PointSet cloud = MakeCloud(o);
  absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, PointFormat::kXyz);
  ASSERT_TRUE(bytes.ok()) << bytes.status();
  EXPECT_EQ(bytes->substr(0, 38), "x y z red green blue nx ny nz radius i");
  absl::StatusOr<PointSet> back = Read(*bytes);
  ASSERT_TRUE(back.ok()) << back.status();
  // Text columns come back as float64 attributes with the same values.
  ExpectSameCloud(cloud, *back, 0.0, /*compare_attribute_types=*/false);
  EXPECT_EQ(back->attributes()[0].type, ScalarType::kFloat64);
}

TEST(XyzTest, CsvFileRoundTrip) {
  const auto dir = testing_io::TempDir("xyz_csv");
  const std::string path = (dir / "cloud.csv").string();
  const PointSet cloud = MakeCloud();
  ASSERT_TRUE(WritePointFile(cloud, path).ok());
  absl::StatusOr<PointSet> back = ReadPointFile(path);
  ASSERT_TRUE(back.ok()) << back.status();
  ExpectSameCloud(cloud, *back, 0.0, false);
}

TEST(XyzTest, HeaderlessColumnsByCount) {
  absl::StatusOr<PointSet> three = Read("1 2 3\n4 5 6\n");
  ASSERT_TRUE(three.ok()) << three.status();
  EXPECT_EQ(three->size(), 2u);
  EXPECT_FALSE(three->has_colors());
  absl::StatusOr<PointSet> seven = Read("# comment\n1,2,3,10,20,30,0.5\n\n4,5,6,40,50,60,0.25\n");
  ASSERT_TRUE(seven.ok()) << seven.status();
  ASSERT_TRUE(seven->has_colors());
  EXPECT_EQ(seven->colors()[1], (Rgba{40, 50, 60, 255}));
  ASSERT_EQ(seven->attributes().size(), 1u);
  EXPECT_EQ(seven->attributes()[0].name, "column_6");
  EXPECT_EQ(seven->attribute(0)[1], 0.25);
  absl::StatusOr<PointSet> nine = Read("0 0 0 0.5 0.5 1 0 0 1\n");
  ASSERT_TRUE(nine.ok());
  ASSERT_TRUE(nine->has_normals());
  EXPECT_EQ(nine->colors()[0], (Rgba{128, 128, 255, 255}));  // unit-range colours
  EXPECT_EQ(nine->normals()[0], Eigen::Vector3f(0, 0, 1));
  absl::StatusOr<PointSet> pts = Read("2\n1 2 3 7\n4 5 6 8\n", "scan.pts");
  ASSERT_TRUE(pts.ok()) << pts.status();
  EXPECT_EQ(pts->size(), 2u);
}

TEST(XyzTest, NamedHeaderInAnyOrder) {
  absl::StatusOr<PointSet> set = Read("//Intensity,Z,Y,X\n7,3,2,1\n");
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_EQ(set->ToWorld(set->positions()[0]), Eigen::Vector3d(1, 2, 3));
  ASSERT_EQ(set->attributes().size(), 1u);
  EXPECT_EQ(set->attributes()[0].name, "Intensity");
}

TEST(XyzTest, BadLinesNameTheLine) {
  EXPECT_TRUE(ErrorMentions(Read("1 2 3\n4 x 6\n").status(), absl::StatusCode::kInvalidArgument,
                            {"test.xyz", "line 2", "'x'"}));
  EXPECT_TRUE(ErrorMentions(Read("1 2 3\n4 5\n").status(), absl::StatusCode::kInvalidArgument,
                            {"test.xyz", "line 2", "expected 3 values, found 2"}));
  EXPECT_TRUE(ErrorMentions(Read("1 2\n").status(), absl::StatusCode::kInvalidArgument,
                            {"line 1", "at least 3"}));
  EXPECT_TRUE(ErrorMentions(Read("a b c\n1 2 3\n").status(), absl::StatusCode::kInvalidArgument,
                            {"line 1", "x, y and z"}));
  EXPECT_TRUE(ErrorMentions(Read("1 2 3\nnan 1 1\n").status(), absl::StatusCode::kInvalidArgument,
                            {"test.xyz", "line 2", "point 1", "non-finite"}));
  ReadOptions drop;
  drop.drop_invalid_points = true;
  ReadReport report;
  absl::StatusOr<PointSet> dropped = Read("1 2 3\nnan 1 1\n", "test.xyz", &report, drop);
  ASSERT_TRUE(dropped.ok());
  EXPECT_EQ(dropped->size(), 1u);
  EXPECT_EQ(report.dropped_invalid, 1u);
  ReadOptions small;
  small.limits.max_points = 2;
  EXPECT_EQ(Read("1 2 3\n1 2 3\n1 2 3\n", "t.xyz", nullptr, small).status().code(),
            absl::StatusCode::kResourceExhausted);
}

TEST(ObjTest, VerticesColoursAndNormals) {
  const std::string obj =
      "# cube corner\nmtllib x.mtl\nv 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 1\n"
      "vn 0 0 1\nvn 0 0 1\nvn 1 0 0\nvt 0 0\nf 1 2 3\n";
  ReadReport report;
  absl::StatusOr<PointSet> set = Read(obj, "mesh.obj", &report);
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_EQ(report.format_detail, "obj vertices");
  ASSERT_EQ(set->size(), 3u);
  EXPECT_EQ(set->colors()[1], (Rgba{0, 255, 0, 255}));
  ASSERT_TRUE(set->has_normals());
  EXPECT_EQ(set->normals()[2], Eigen::Vector3f(1, 0, 0));
  // vn counts that do not match v are ignored.
  absl::StatusOr<PointSet> partial = Read("v 0 0 0\nv 1 1 1\nvn 0 0 1\n", "a.obj");
  ASSERT_TRUE(partial.ok());
  EXPECT_FALSE(partial->has_normals());
  EXPECT_FALSE(partial->has_colors());
  EXPECT_TRUE(ErrorMentions(Read("v 0 0\n", "a.obj").status(), absl::StatusCode::kInvalidArgument,
                            {"a.obj", "line 1"}));
  EXPECT_TRUE(ErrorMentions(Read("v 0 0 0\nv 0 nan 0\n", "a.obj").status(),
                            absl::StatusCode::kInvalidArgument, {"a.obj", "line 2", "vertex 1"}));
}

TEST(ObjTest, WriterRoundTrip) {
  testing_io::CloudOptions o;
  o.attributes = false;
  const PointSet cloud = MakeCloud(o);
  absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, PointFormat::kObj);
  ASSERT_TRUE(bytes.ok());
  absl::StatusOr<PointSet> back = Read(*bytes, "a.obj");
  ASSERT_TRUE(back.ok()) << back.status();
  ExpectSameCloud(cloud, *back, 0.0);
}

TEST(FormatTest, ExtensionsAndSniffing) {
  EXPECT_EQ(FormatFromPath("a/b.PLY"), PointFormat::kPly);
  EXPECT_EQ(FormatFromPath("x.pcd"), PointFormat::kPcd);
  EXPECT_EQ(FormatFromPath("x.las"), PointFormat::kLas);
  EXPECT_EQ(FormatFromPath("x.csv"), PointFormat::kXyz);
  EXPECT_EQ(FormatFromPath("x.pts"), PointFormat::kXyz);
  EXPECT_EQ(FormatFromPath("x.obj"), PointFormat::kObj);
  EXPECT_EQ(FormatFromPath("dir.ply/file"), PointFormat::kUnknown);
  EXPECT_EQ(FormatName(PointFormat::kLas), "las");
  const PointSet cloud = MakeCloud();
  for (PointFormat f : {PointFormat::kPly, PointFormat::kPcd, PointFormat::kLas}) {
    absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, f);
    ASSERT_TRUE(bytes.ok());
    ReadReport report;
    ASSERT_TRUE(ReadPointBuffer(Bytes(*bytes), "upload", {}, &report).ok());
    EXPECT_EQ(report.format_detail.substr(0, 3), FormatName(f));
  }
  EXPECT_EQ(WritePointFile(cloud, ::testing::TempDir() + "/x.unknown").code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(FormatTest, EmptySetWritesAndReadsInEveryFormat) {
  const PointSet empty;
  for (PointFormat f : {PointFormat::kPly, PointFormat::kPcd, PointFormat::kLas, PointFormat::kXyz,
                        PointFormat::kObj}) {
    absl::StatusOr<std::string> bytes = WritePointBuffer(empty, f);
    ASSERT_TRUE(bytes.ok()) << FormatName(f);
    absl::StatusOr<PointSet> back =
        ReadPointBuffer(Bytes(*bytes), std::string("e.") + std::string(FormatName(f)));
    ASSERT_TRUE(back.ok()) << FormatName(f) << ": " << back.status();
    EXPECT_TRUE(back->empty());
  }
}

}  // namespace
}  // namespace scanclean
