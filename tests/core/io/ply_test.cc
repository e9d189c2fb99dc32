#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <string>

#include "server/core/io/point_file.h"
#include "tests/core/io/io_test_util.h"

namespace scanclean {
namespace {

using testing_io::Bytes;
using testing_io::ErrorMentions;
using testing_io::ExpectSameCloud;
using testing_io::MakeCloud;
using testing_io::Put;
using testing_io::PutBigEndian;

absl::StatusOr<PointSet> ReadPly(const std::string& bytes, ReadReport* report = nullptr,
                                 ReadOptions options = {}) {
  return ReadPointBuffer(Bytes(bytes), "test.ply", options, report);
}

TEST(PlyTest, BinaryRoundTripKeepsEveryColumn) {
  testing_io::CloudOptions o;
  o.radii = true;
  const PointSet cloud = MakeCloud(o);
  absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, PointFormat::kPly);
  ASSERT_TRUE(bytes.ok()) << bytes.status();
  ReadReport report;
  absl::StatusOr<PointSet> back = ReadPly(*bytes, &report);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(report.format_detail, "ply binary_little_endian");
  EXPECT_EQ(report.points_in_file, cloud.size());
  ExpectSameCloud(cloud, *back, 0.0);
  for (Slot s = 0; s < back->size(); ++s) EXPECT_EQ(back->id(s), s);
}

TEST(PlyTest, AsciiRoundTripKeepsEveryColumn) {
  testing_io::CloudOptions o;
  o.radii = true;
  const PointSet cloud = MakeCloud(o);
  WriteOptions w;
  w.binary = false;
  absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, PointFormat::kPly, w);
  ASSERT_TRUE(bytes.ok()) << bytes.status();
  ASSERT_NE(bytes->find("format ascii 1.0"), std::string::npos);
  ReadReport report;
  absl::StatusOr<PointSet> back = ReadPly(*bytes, &report);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(report.format_detail, "ply ascii");
  ExpectSameCloud(cloud, *back, 0.0);
}

TEST(PlyTest, FarOriginRoundTripsThroughDoublePositions) {
  testing_io::CloudOptions o;
  o.origin = Eigen::Vector3d(512345.0, 5401234.0, 300.0);
  const PointSet cloud = MakeCloud(o);
  absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, PointFormat::kPly);
  ASSERT_TRUE(bytes.ok());
  EXPECT_NE(bytes->find("property double x"), std::string::npos);
  absl::StatusOr<PointSet> back = ReadPly(*bytes);
  ASSERT_TRUE(back.ok()) << back.status();
  // The reader picks a rounded centre as origin; local offsets stay small.
  EXPECT_EQ(back->origin(), Eigen::Vector3d(512345.0, 5401234.0, 300.0));
  EXPECT_LE(back->LocalBounds().max().cwiseAbs().maxCoeff(), 1.0f);
  ExpectSameCloud(cloud, *back, 0.0);
}

// A big-endian file with every scalar type and alias, a face element before the vertices
// (with a list) and a range_grid element after them.
std::string BigEndianAllTypes() {
  std::string s =
      "ply\nformat binary_big_endian 1.0\ncomment all types\n"
      "element face 2\nproperty list uchar int vertex_indices\nproperty uchar flags\n"
      "element vertex 2\n"
      "property double x\nproperty float32 y\nproperty int z\n"
      "property char a\nproperty uchar b\nproperty short c\nproperty ushort d\n"
      "property uint e\nproperty int8 f\nproperty uint8 g\nproperty int16 h\n"
      "property uint16 i\nproperty int32 j\nproperty uint32 k\nproperty float l\n"
      "property float64 m\n"
      "element range_grid 3\nproperty list uchar int vertex_indices\n"
      "end_header\n";
  // faces: [3: 0 1 2] flags 9 ; [0] flags 1
  s.push_back(3);
  for (int v : {0, 1, 2}) PutBigEndian<std::int32_t>(&s, v);
  s.push_back(9);
  s.push_back(0);
  s.push_back(1);
  for (int p = 0; p < 2; ++p) {
    PutBigEndian<double>(&s, 1.5 + p);
    PutBigEndian<float>(&s, -2.25f);
    PutBigEndian<std::int32_t>(&s, 7 - p);
    PutBigEndian<std::int8_t>(&s, -5);
    PutBigEndian<std::uint8_t>(&s, 250);
    PutBigEndian<std::int16_t>(&s, -30000);
    PutBigEndian<std::uint16_t>(&s, 60000);
    PutBigEndian<std::uint32_t>(&s, 4000000000u);
    PutBigEndian<std::int8_t>(&s, 100);
    PutBigEndian<std::uint8_t>(&s, 1);
    PutBigEndian<std::int16_t>(&s, 2);
    PutBigEndian<std::uint16_t>(&s, 3);
    PutBigEndian<std::int32_t>(&s, -4);
    PutBigEndian<std::uint32_t>(&s, 5);
    PutBigEndian<float>(&s, 0.5f);
    PutBigEndian<double>(&s, 1e-300);
  }
  // range_grid: [1: 0] [0] [1: 1]
  s.push_back(1);
  PutBigEndian<std::int32_t>(&s, 0);
  s.push_back(0);
  s.push_back(1);
  PutBigEndian<std::int32_t>(&s, 1);
  return s;
}

TEST(PlyTest, BigEndianEveryTypeAndSkippedElements) {
  ReadReport report;
  absl::StatusOr<PointSet> set = ReadPly(BigEndianAllTypes(), &report);
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_EQ(report.format_detail, "ply binary_big_endian");
  ASSERT_EQ(set->size(), 2u);
  EXPECT_EQ(set->ToWorld(set->positions()[1]), Eigen::Vector3d(2.5, -2.25, 6.0));
  const struct {
    const char* name;
    ScalarType type;
    double value;
  } expected[] = {
      {"a", ScalarType::kInt8, -5},        {"b", ScalarType::kUInt8, 250},
      {"c", ScalarType::kInt16, -30000},   {"d", ScalarType::kUInt16, 60000},
      {"e", ScalarType::kUInt32, 4e9},     {"f", ScalarType::kInt8, 100},
      {"g", ScalarType::kUInt8, 1},        {"h", ScalarType::kInt16, 2},
      {"i", ScalarType::kUInt16, 3},       {"j", ScalarType::kInt32, -4},
      {"k", ScalarType::kUInt32, 5},       {"l", ScalarType::kFloat32, 0.5},
      {"m", ScalarType::kFloat64, 1e-300},
  };
  for (const auto& e : expected) {
    const int index = set->FindAttribute(e.name);
    ASSERT_GE(index, 0) << e.name;
    EXPECT_EQ(set->attributes()[index].type, e.type) << e.name;
    EXPECT_EQ(set->attribute(index)[1], e.value) << e.name;
  }
  EXPECT_EQ(set->metadata().at("ply.comment"), "all types");
}

TEST(PlyTest, AsciiSkipsListElementsAroundVertices) {
  const std::string s =
      "ply\r\nformat ascii 1.0\r\nelement face 1\r\nproperty list uchar int vertex_indices\r\n"
      "element vertex 3\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\n"
      "property list uchar float extra\r\n"
      "element range_grid 2\r\nproperty list uchar int vertex_indices\r\nend_header\r\n"
      "3 0 1 2\r\n0 0 0 2 9 9\r\n1 0 0 0\r\n+2.5 -1e1 .5 1 7\r\n0\r\n1 2\r\n";
  absl::StatusOr<PointSet> set = ReadPly(s);
  ASSERT_TRUE(set.ok()) << set.status();
  ASSERT_EQ(set->size(), 3u);
  EXPECT_EQ(set->positions()[2], Eigen::Vector3f(2.5f, -10.0f, 0.5f));
  EXPECT_TRUE(set->attributes().empty());
}

TEST(PlyTest, FloatColoursKeepTheirTypeOnExport) {
  const std::string s =
      "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
      "property float z\nproperty float red\nproperty float green\nproperty float blue\n"
      "property float alpha\nproperty float nx\nproperty float ny\nproperty float nz\n"
      "property float radius\nend_header\n"
      "0 0 0 1 0 0.5 1 0 0 1 0.25\n1 1 1 0 1 0 0 0 1 0 0.5\n";
  absl::StatusOr<PointSet> set = ReadPly(s);
  ASSERT_TRUE(set.ok()) << set.status();
  ASSERT_TRUE(set->has_colors() && set->has_normals() && set->has_radii());
  EXPECT_EQ(set->colors()[0], (Rgba{255, 0, 128, 255}));
  EXPECT_EQ(set->colors()[1], (Rgba{0, 255, 0, 0}));
  EXPECT_EQ(set->normals()[1], Eigen::Vector3f(0, 1, 0));
  EXPECT_EQ(set->radii()[0], 0.25f);
  EXPECT_EQ(set->metadata().at("ply.color_type"), "float32");
  absl::StatusOr<std::string> out = WritePointBuffer(*set, PointFormat::kPly);
  ASSERT_TRUE(out.ok());
  EXPECT_NE(out->find("property float red"), std::string::npos);
  EXPECT_NE(out->find("property float alpha"), std::string::npos);
  absl::StatusOr<PointSet> back = ReadPly(*out);
  ASSERT_TRUE(back.ok());
  ExpectSameCloud(*set, *back, 0.0);
}

TEST(PlyTest, UcharColoursAndOtherPropertiesAsAttributes) {
  std::string s =
      "ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\n"
      "property float y\nproperty float z\nproperty uchar red\nproperty uchar green\n"
      "property uchar blue\nproperty float confidence\nproperty ushort quality\nend_header\n";
  for (float v : {1.0f, 2.0f, 3.0f}) Put(&s, v);
  s += std::string("\x0a\x14\x1e", 3);
  Put(&s, 0.75f);
  Put<std::uint16_t>(&s, 4321);
  absl::StatusOr<PointSet> set = ReadPly(s);
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_EQ(set->colors()[0], (Rgba{10, 20, 30, 255}));
  ASSERT_EQ(set->attributes().size(), 2u);
  EXPECT_EQ(set->attributes()[1], (AttributeSpec{"quality", ScalarType::kUInt16}));
  EXPECT_EQ(set->attribute(1)[0], 4321.0);
  EXPECT_EQ(set->attribute(0)[0], 0.75);
}

std::string SimpleBinaryHeader(std::uint64_t count) {
  return "ply\nformat binary_little_endian 1.0\nelement vertex " + std::to_string(count) +
         "\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
}

TEST(PlyTest, TruncatedBinaryNamesFileAndOffset) {
  std::string s = SimpleBinaryHeader(3);
  for (int i = 0; i < 7; ++i) Put(&s, 1.0f);
  absl::StatusOr<PointSet> set = ReadPly(s);
  EXPECT_TRUE(ErrorMentions(set.status(), absl::StatusCode::kInvalidArgument,
                            {"test.ply", "byte", "3 vertices", "28 bytes follow"}));
}

TEST(PlyTest, TruncatedListElementNamesIt) {
  std::string s = SimpleBinaryHeader(1);
  s.insert(s.find("end_header"), "element face 2\nproperty list uchar int vertex_indices\n");
  for (int i = 0; i < 3; ++i) Put(&s, 1.0f);
  s.push_back(3);
  Put<std::int32_t>(&s, 0);
  absl::StatusOr<PointSet> set = ReadPly(s);
  EXPECT_TRUE(ErrorMentions(set.status(), absl::StatusCode::kInvalidArgument,
                            {"test.ply", "byte", "face 0 of 2"}));
}

TEST(PlyTest, AbsurdCountsAreRejectedBeforeAllocating) {
  std::string s = SimpleBinaryHeader(400'000'000ull);
  Put(&s, 1.0f);
  ReadOptions small;
  small.limits.max_points = 1000;
  EXPECT_TRUE(ErrorMentions(ReadPly(s, nullptr, small).status(),
                            absl::StatusCode::kResourceExhausted, {"test.ply", "limit"}));
  // Within the limits but far beyond the bytes present.
  EXPECT_TRUE(ErrorMentions(ReadPly(s).status(), absl::StatusCode::kInvalidArgument,
                            {"test.ply", "byte", "400000000 vertices"}));
  std::string ascii =
      "ply\nformat ascii 1.0\nelement vertex 90000000\nproperty float x\n"
      "property float y\nproperty float z\nend_header\n1 2 3\n";
  EXPECT_TRUE(ErrorMentions(ReadPly(ascii).status(), absl::StatusCode::kInvalidArgument,
                            {"test.ply", "line 8", "90000000 vertices"}));
  std::string faces =
      "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
      "property float y\nproperty float z\nelement face 1\n"
      "property list uint int vertex_indices\nend_header\n1 2 3\n4000000000 1\n";
  EXPECT_TRUE(ErrorMentions(ReadPly(faces).status(), absl::StatusCode::kInvalidArgument,
                            {"test.ply", "line 11", "list length"}));
}

TEST(PlyTest, HeaderErrorsNameTheLine) {
  EXPECT_TRUE(ErrorMentions(ReadPly("ply\nformat ascii 1.0\nelement vertex 1\n"
                                    "property quad x\nend_header\n")
                                .status(),
                            absl::StatusCode::kInvalidArgument,
                            {"test.ply", "line 4", "unknown property type"}));
  EXPECT_TRUE(ErrorMentions(ReadPly("ply\nformat ascii 1.0\nelement vertex 1\n").status(),
                            absl::StatusCode::kInvalidArgument, {"test.ply", "end_header"}));
  EXPECT_TRUE(ErrorMentions(ReadPly("plx\n").status(), absl::StatusCode::kInvalidArgument,
                            {"test.ply", "byte 0", "magic"}));
  EXPECT_TRUE(ErrorMentions(ReadPly("ply\nformat ascii 1.0\nelement vertex 1\n"
                                    "property float x\nend_header\n1\n")
                                .status(),
                            absl::StatusCode::kInvalidArgument, {"x, y or z"}));
  EXPECT_TRUE(ErrorMentions(ReadPly("ply\nformat ascii 1.0\nelement vertex 1\n"
                                    "property float x\nproperty float y\nproperty float z\n"
                                    "property float x\nend_header\n1 2 3 4\n")
                                .status(),
                            absl::StatusCode::kInvalidArgument, {"duplicate"}));
}

TEST(PlyTest, AsciiGarbageNamesLineAndToken) {
  const std::string s =
      "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n"
      "property float y\nproperty float z\nend_header\n1 2 3\n4 five 6\n";
  EXPECT_TRUE(ErrorMentions(ReadPly(s).status(), absl::StatusCode::kInvalidArgument,
                            {"test.ply", "line 9", "vertex 1 of 2", "'five'"}));
}

TEST(PlyTest, NonFiniteCoordinatesAreErrorsUnlessDropped) {
  std::string s = SimpleBinaryHeader(3);
  for (float v :
       {0.0f, 0.0f, 0.0f, 1.0f, std::numeric_limits<float>::quiet_NaN(), 1.0f, 2.0f, 2.0f, 2.0f}) {
    Put(&s, v);
  }
  EXPECT_TRUE(ErrorMentions(ReadPly(s).status(), absl::StatusCode::kInvalidArgument,
                            {"test.ply", "vertex 1", "non-finite"}));
  ReadOptions drop;
  drop.drop_invalid_points = true;
  ReadReport report;
  absl::StatusOr<PointSet> set = ReadPly(s, &report, drop);
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_EQ(set->size(), 2u);
  EXPECT_EQ(report.dropped_invalid, 1u);
  EXPECT_EQ(report.points_in_file, 3u);
  EXPECT_EQ(set->positions()[1], Eigen::Vector3f(2, 2, 2));
  const std::string ascii =
      "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n"
      "property float y\nproperty float z\nend_header\n1 2 3\ninf 0 0\n";
  EXPECT_TRUE(ErrorMentions(ReadPly(ascii).status(), absl::StatusCode::kInvalidArgument,
                            {"line 9", "vertex 1"}));
}

TEST(PlyTest, EmptyVertexElementGivesEmptySet) {
  absl::StatusOr<PointSet> set = ReadPly(SimpleBinaryHeader(0));
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_TRUE(set->empty());
}

TEST(PlyTest, CancellationAndProgress) {
  testing_io::CloudOptions o;
  o.points = 300000;
  o.attributes = false;
  const PointSet cloud = MakeCloud(o);
  absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, PointFormat::kPly);
  ASSERT_TRUE(bytes.ok());
  std::vector<double> fractions;
  Interrupter progress([&](std::string_view stage, double f) {
    EXPECT_EQ(stage, "read");
    fractions.push_back(f);
  });
  ASSERT_TRUE(ReadPointBuffer(Bytes(*bytes), "big.ply", {}, nullptr, &progress).ok());
  ASSERT_GE(fractions.size(), 2u);
  EXPECT_EQ(fractions.back(), 1.0);
  EXPECT_TRUE(std::is_sorted(fractions.begin(), fractions.end()));
  Interrupter cancelled;
  cancelled.Cancel();
  EXPECT_EQ(ReadPointBuffer(Bytes(*bytes), "big.ply", {}, nullptr, &cancelled).status().code(),
            absl::StatusCode::kCancelled);
  EXPECT_EQ(WritePointBuffer(cloud, PointFormat::kPly, {}, &cancelled).status().code(),
            absl::StatusCode::kCancelled);
}

TEST(PlyTest, WritesOnlyLivePoints) {
  PointSet cloud = MakeCloud();
  ASSERT_TRUE(cloud.Erase(3));
  ASSERT_TRUE(cloud.Erase(10));
  absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, PointFormat::kPly);
  ASSERT_TRUE(bytes.ok());
  absl::StatusOr<PointSet> back = ReadPly(*bytes);
  ASSERT_TRUE(back.ok());
  ASSERT_EQ(back->size(), cloud.size());
  EXPECT_EQ(back->positions()[3], cloud.positions()[4]);
}

TEST(PlyTest, FileRoundTripAndMissingFile) {
  const auto dir = testing_io::TempDir("ply_file");
  const std::string path = (dir / "cloud.ply").string();
  const PointSet cloud = MakeCloud();
  ASSERT_TRUE(WritePointFile(cloud, path).ok());
  absl::StatusOr<PointSet> back = ReadPointFile(path);
  ASSERT_TRUE(back.ok()) << back.status();
  ExpectSameCloud(cloud, *back, 0.0);
  EXPECT_EQ(ReadPointFile((dir / "missing.ply").string()).status().code(),
            absl::StatusCode::kNotFound);
  ReadOptions tiny;
  tiny.limits.max_bytes = 100;
  EXPECT_EQ(ReadPointFile(path, tiny).status().code(), absl::StatusCode::kResourceExhausted);
}

}  // namespace
}  // namespace scanclean
