#include <gtest/gtest.h>
#include <lzf.h>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "server/core/io/point_file.h"
#include "tests/core/io/io_test_util.h"

namespace scanclean {
namespace {

using testing_io::Bytes;
using testing_io::ErrorMentions;
using testing_io::ExpectSameCloud;
using testing_io::MakeCloud;
using testing_io::Put;

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

absl::StatusOr<PointSet> ReadPcd(const std::string& bytes, ReadReport* report = nullptr,
                                 ReadOptions options = {}) {
  return ReadPointBuffer(Bytes(bytes), "test.pcd", options, report);
}

TEST(PcdTest, BinaryAndAsciiRoundTrips) {
  testing_io::CloudOptions o;
  o.radii = true;
  const PointSet cloud = MakeCloud(o);
  for (bool binary : {true, false}) {
    WriteOptions w;
    w.binary = binary;
    absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, PointFormat::kPcd, w);
    ASSERT_TRUE(bytes.ok()) << bytes.status();
    ReadReport report;
    absl::StatusOr<PointSet> back = ReadPcd(*bytes, &report);
    ASSERT_TRUE(back.ok()) << back.status();
    EXPECT_EQ(report.format_detail, binary ? "pcd binary" : "pcd ascii");
    ExpectSameCloud(cloud, *back, 0.0);
  }
}

TEST(PcdTest, AlphaSurvivesThroughRgba) {
  PointSet cloud = MakeCloud();
  cloud.mutable_colors()[5].a = 17;
  for (bool binary : {true, false}) {
    WriteOptions w;
    w.binary = binary;
    absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, PointFormat::kPcd, w);
    ASSERT_TRUE(bytes.ok());
    EXPECT_NE(bytes->find(" rgba"), std::string::npos);
    absl::StatusOr<PointSet> back = ReadPcd(*bytes);
    ASSERT_TRUE(back.ok());
    ExpectSameCloud(cloud, *back, 0.0);
  }
}

// An organised 3x2 cloud, x y z rgba normal_x.. and a COUNT 2 field, field-major and LZF
// compressed, with two NaN pixels.
std::string CompressedOrganised(std::string* raw_out = nullptr) {
  const float xs[6] = {0, 1, kNaN, 3, 4, kNaN};
  std::string raw;
  for (int i = 0; i < 6; ++i) Put(&raw, xs[i]);                           // x
  for (int i = 0; i < 6; ++i) Put(&raw, 10.0f + i);                       // y
  for (int i = 0; i < 6; ++i) Put(&raw, i == 2 ? kNaN : 20.0f);           // z
  for (int i = 0; i < 6; ++i) Put<std::uint32_t>(&raw, 0x80102030u + i);  // rgba
  for (int i = 0; i < 6; ++i) Put(&raw, 1.0f);                            // normal_x
  for (int i = 0; i < 6; ++i) Put(&raw, 0.0f);                            // normal_y
  for (int i = 0; i < 6; ++i) Put(&raw, 0.0f);                            // normal_z
  for (int i = 0; i < 6; ++i) {                                           // hist (COUNT 2)
    Put<std::int16_t>(&raw, static_cast<std::int16_t>(-i));
    Put<std::int16_t>(&raw, static_cast<std::int16_t>(100 + i));
  }
  if (raw_out != nullptr) *raw_out = raw;
  std::vector<char> packed(raw.size() * 2 + 64);
  const unsigned n = lzf_compress(raw.data(), raw.size(), packed.data(), packed.size());
  EXPECT_GT(n, 0u);
  std::string s =
      "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
      "FIELDS x y z rgba normal_x normal_y normal_z hist\nSIZE 4 4 4 4 4 4 4 2\n"
      "TYPE F F F U F F F I\nCOUNT 1 1 1 1 1 1 1 2\nWIDTH 3\nHEIGHT 2\n"
      "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 6\nDATA binary_compressed\n";
  Put<std::uint32_t>(&s, n);
  Put<std::uint32_t>(&s, static_cast<std::uint32_t>(raw.size()));
  s.append(packed.data(), n);
  return s;
}

TEST(PcdTest, CompressedOrganisedDropsNaNPixels) {
  ReadReport report;
  absl::StatusOr<PointSet> set = ReadPcd(CompressedOrganised(), &report);
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_EQ(report.format_detail, "pcd binary_compressed");
  EXPECT_EQ(report.points_in_file, 6u);
  EXPECT_EQ(report.dropped_invalid, 2u);
  ASSERT_EQ(set->size(), 4u);
  // Kept pixels 0, 1, 3, 4.
  EXPECT_EQ(set->ToWorld(set->positions()[2]), Eigen::Vector3d(3, 13, 20));
  EXPECT_EQ(set->colors()[2], (Rgba{0x10, 0x20, 0x33, 0x80}));
  EXPECT_EQ(set->normals()[3], Eigen::Vector3f(1, 0, 0));
  const int h0 = set->FindAttribute("hist_0"), h1 = set->FindAttribute("hist_1");
  ASSERT_GE(h0, 0);
  ASSERT_GE(h1, 0);
  EXPECT_EQ(set->attributes()[h0].type, ScalarType::kInt16);
  EXPECT_EQ(set->attribute(h0)[3], -4.0);
  EXPECT_EQ(set->attribute(h1)[3], 104.0);
  EXPECT_EQ(set->metadata().at("pcd.height"), "2");
}

TEST(PcdTest, RgbFloatBitPatternAndAsciiNaN) {
  std::uint32_t bits = 0x00FF8001u;
  float packed;
  std::memcpy(&packed, &bits, 4);
  std::string s =
      "VERSION .7\nFIELDS x y z rgb intensity _\nSIZE 4 4 4 4 4 1\nTYPE F F F F F U\n"
      "WIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA binary\n";
  for (int i = 0; i < 3; ++i) {
    Put(&s, static_cast<float>(i));
    Put(&s, i == 1 ? kNaN : 0.0f);
    Put(&s, 0.0f);
    Put(&s, packed);
    Put(&s, 0.5f * i);
    s.push_back('\x7f');
  }
  ReadReport report;
  absl::StatusOr<PointSet> set = ReadPcd(s, &report);
  ASSERT_TRUE(set.ok()) << set.status();
  ASSERT_EQ(set->size(), 2u);
  EXPECT_EQ(report.dropped_invalid, 1u);
  EXPECT_EQ(set->colors()[1], (Rgba{0xFF, 0x80, 0x01, 255}));
  ASSERT_EQ(set->attributes().size(), 1u);
  EXPECT_EQ(set->attribute(0)[1], 1.0);

  const std::string ascii =
      "FIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\n"
      "DATA ascii\n1 2 3 4286611456\nnan nan nan 0\n";
  absl::StatusOr<PointSet> a = ReadPcd(ascii, &report);
  ASSERT_TRUE(a.ok()) << a.status();
  ASSERT_EQ(a->size(), 1u);
  EXPECT_EQ(report.dropped_invalid, 1u);
  EXPECT_EQ(a->colors()[0], (Rgba{0x80, 0x80, 0x00, 255}));
}

TEST(PcdTest, BadHeadersNameTheProblem) {
  const std::string fields = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n";
  EXPECT_TRUE(ErrorMentions(ReadPcd(fields + "WIDTH 5\nHEIGHT 2\nPOINTS 7\nDATA binary\n").status(),
                            absl::StatusCode::kInvalidArgument, {"test.pcd", "is not POINTS 7"}));
  EXPECT_TRUE(ErrorMentions(
      ReadPcd("FIELDS x y z\nSIZE 4 4 3\nTYPE F F F\nWIDTH 1\nDATA ascii\n0 0 0\n").status(),
      absl::StatusCode::kInvalidArgument, {"test.pcd", "unknown type F of size 3"}));
  EXPECT_TRUE(ErrorMentions(
      ReadPcd("FIELDS x y z\nSIZE 4 4 4\nTYPE F F Q\nWIDTH 1\nDATA ascii\n0 0 0\n").status(),
      absl::StatusCode::kInvalidArgument, {"test.pcd", "unknown type Q"}));
  EXPECT_TRUE(ErrorMentions(ReadPcd(fields + "WIDTH 1\nDATA lzma\n").status(),
                            absl::StatusCode::kInvalidArgument, {"test.pcd", "line 5", "DATA"}));
  EXPECT_TRUE(ErrorMentions(ReadPcd(fields + "WIDTH 1\n").status(),
                            absl::StatusCode::kInvalidArgument, {"test.pcd", "no DATA line"}));
  EXPECT_TRUE(ErrorMentions(ReadPcd("FIELDS a b c\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\n"
                                    "DATA ascii\n1 2 3\n")
                                .status(),
                            absl::StatusCode::kInvalidArgument, {"x, y or z"}));
  ReadOptions small;
  small.limits.max_points = 10;
  EXPECT_TRUE(
      ErrorMentions(ReadPcd(fields + "WIDTH 4000000000\nDATA binary\n", nullptr, small).status(),
                    absl::StatusCode::kResourceExhausted, {"test.pcd", "limit"}));
}

TEST(PcdTest, TruncatedAndLyingBodies) {
  const std::string header = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 3\nDATA binary\n";
  std::string s = header;
  for (int i = 0; i < 8; ++i) Put(&s, 1.0f);
  EXPECT_TRUE(ErrorMentions(ReadPcd(s).status(), absl::StatusCode::kInvalidArgument,
                            {"test.pcd", "byte", "3 points of 12 bytes", "32 bytes follow"}));
  const std::string ascii =
      "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nDATA ascii\n1.00 2.00 3.00\n4.00 5.00\n";
  EXPECT_TRUE(ErrorMentions(ReadPcd(ascii).status(), absl::StatusCode::kInvalidArgument,
                            {"test.pcd", "line ", "point 1 of 2", "end of file"}));

  std::string raw;
  const std::string good = CompressedOrganised(&raw);
  const std::size_t data = good.find("binary_compressed\n") + 18;
  std::string lying = good;
  std::uint32_t huge = 0xFFFFFFF0u;
  std::memcpy(lying.data() + data + 4, &huge, 4);
  EXPECT_TRUE(ErrorMentions(ReadPcd(lying).status(), absl::StatusCode::kInvalidArgument,
                            {"test.pcd", "byte", "uncompressed size"}));
  std::string big_packed = good;
  std::memcpy(big_packed.data() + data, &huge, 4);
  EXPECT_TRUE(ErrorMentions(ReadPcd(big_packed).status(), absl::StatusCode::kInvalidArgument,
                            {"test.pcd", "compressed block"}));
  std::string corrupt = good;
  corrupt[data + 8] = '\xff';  // a back reference before the start of the output
  corrupt[data + 9] = '\xff';
  EXPECT_TRUE(ErrorMentions(ReadPcd(corrupt).status(), absl::StatusCode::kInvalidArgument,
                            {"test.pcd", "LZF"}));
  EXPECT_TRUE(ErrorMentions(ReadPcd(good.substr(0, data + 3)).status(),
                            absl::StatusCode::kInvalidArgument, {"test.pcd", "byte"}));
}

TEST(PcdTest, FarCoordinatesUseDoublesAndRoundedOrigin) {
  testing_io::CloudOptions o;
  o.origin = Eigen::Vector3d(512000.0, 5403000.0, 0.0);
  o.attributes = false;
  const PointSet cloud = MakeCloud(o);
  absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, PointFormat::kPcd);
  ASSERT_TRUE(bytes.ok());
  EXPECT_NE(bytes->find("TYPE F F F"), std::string::npos);
  EXPECT_NE(bytes->find("SIZE 8 8 8"), std::string::npos);
  absl::StatusOr<PointSet> back = ReadPcd(*bytes);
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->origin(), Eigen::Vector3d(512000.0, 5403000.0, 0.0));
  ExpectSameCloud(cloud, *back, 0.0);
}

}  // namespace
}  // namespace scanclean
