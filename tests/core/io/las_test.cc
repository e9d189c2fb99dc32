#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "server/core/io/point_file.h"
#include "tests/core/io/io_test_util.h"

namespace scanclean {
namespace {

using testing_io::Bytes;
using testing_io::ErrorMentions;
using testing_io::ExpectSameCloud;
using testing_io::Put;

absl::StatusOr<PointSet> ReadLas(const std::string& bytes, ReadReport* report = nullptr,
                                 ReadOptions options = {}) {
  return ReadPointBuffer(Bytes(bytes), "test.las", options, report);
}

// One VLR (54-byte header + payload) as a CRS would be stored.
std::string MakeVlr(const std::string& user, std::uint16_t record_id, const std::string& payload) {
  std::string v;
  Put<std::uint16_t>(&v, 0);
  std::string id = user;
  id.resize(16, '\0');
  v += id;
  Put<std::uint16_t>(&v, record_id);
  Put<std::uint16_t>(&v, static_cast<std::uint16_t>(payload.size()));
  std::string description = "test record";
  description.resize(32, '\0');
  v += description;
  v += payload;
  return v;
}

// A hand-made LAS 1.2, PDF 3 file of two points with every field set.
std::string HandMadeLas12(std::uint32_t declared_points = 2) {
  const std::string vlr = MakeVlr("LASF_Projection", 34735, std::string(16, '\x01'));
  std::string h(227, '\0');
  std::memcpy(h.data(), "LASF", 4);
  h[24] = 1;
  h[25] = 2;
  auto put = [&](std::size_t at, auto v) { std::memcpy(h.data() + at, &v, sizeof(v)); };
  put(94, std::uint16_t{227});
  put(96, static_cast<std::uint32_t>(227 + vlr.size()));
  put(100, std::uint32_t{1});
  h[104] = 3;
  put(105, std::uint16_t{34});
  put(107, declared_points);
  for (int k = 0; k < 3; ++k) {
    put(131 + 8 * k, 0.01);
    put(155 + 8 * k, k == 2 ? 0.0 : 1000.0 * (k + 1));
  }
  std::string s = h + vlr;
  for (int i = 0; i < 2; ++i) {
    Put<std::int32_t>(&s, 12345 + i);                         // X -> 1123.45
    Put<std::int32_t>(&s, -500);                              // Y -> 1995.00
    Put<std::int32_t>(&s, 40000);                             // Z -> 400.00
    Put<std::uint16_t>(&s, 300 + i);                          // intensity
    s.push_back(static_cast<char>(2 | (3 << 3) | (1 << 6)));  // return 2 of 3, scan dir 1
    s.push_back(static_cast<char>(6 | (1 << 7)));             // class 6, withheld
    s.push_back(static_cast<char>(-12));                      // scan angle rank
    s.push_back(7);                                           // user data
    Put<std::uint16_t>(&s, 4242);                             // point source
    Put<double>(&s, 123456.5 + i);                            // gps time
    Put<std::uint16_t>(&s, 200);                              // r g b (8-bit values)
    Put<std::uint16_t>(&s, 100);
    Put<std::uint16_t>(&s, 50);
  }
  return s;
}

double Attr(const PointSet& set, const char* name, Slot slot) {
  const int index = set.FindAttribute(name);
  EXPECT_GE(index, 0) << name;
  return index >= 0 ? set.attribute(index)[slot] : -1.0;
}

TEST(LasTest, ReadsEveryFieldOfFormat3) {
  ReadReport report;
  absl::StatusOr<PointSet> set = ReadLas(HandMadeLas12(), &report);
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_EQ(report.format_detail, "las 1.2 pdf 3");
  ASSERT_EQ(set->size(), 2u);
  const Eigen::Vector3d w = set->ToWorld(set->positions()[1]);
  EXPECT_NEAR(w.x(), 1123.46, 1e-9 + 1e-4);
  EXPECT_NEAR(w.y(), 1995.0, 1e-4);
  EXPECT_NEAR(w.z(), 400.0, 1e-4);
  EXPECT_EQ(Attr(*set, "intensity", 1), 301);
  EXPECT_EQ(Attr(*set, "return_number", 0), 2);
  EXPECT_EQ(Attr(*set, "number_of_returns", 0), 3);
  EXPECT_EQ(Attr(*set, "scan_direction_flag", 0), 1);
  EXPECT_EQ(Attr(*set, "edge_of_flight_line", 0), 0);
  EXPECT_EQ(Attr(*set, "classification", 0), 6);
  EXPECT_EQ(Attr(*set, "withheld", 0), 1);
  EXPECT_EQ(Attr(*set, "synthetic", 0), 0);
  EXPECT_EQ(Attr(*set, "scan_angle_rank", 0), -12);
  EXPECT_EQ(Attr(*set, "user_data", 0), 7);
  EXPECT_EQ(Attr(*set, "point_source_id", 0), 4242);
  EXPECT_EQ(Attr(*set, "gps_time", 1), 123457.5);
  EXPECT_EQ(Attr(*set, "red", 0), 200);
  // 16-bit fields holding 8-bit values map straight to the colour column.
  EXPECT_EQ(set->colors()[0], (Rgba{200, 100, 50, 255}));
  EXPECT_EQ(set->metadata().at("las.scale"), "0.01 0.01 0.01");
  EXPECT_EQ(set->metadata().at("las.offset"), "1000 2000 0");
  EXPECT_EQ(set->metadata().at("las.vlr_count"), "1");
}

TEST(LasTest, RoundTripPreservesFieldsScaleOffsetAndVlrs) {
  const std::string original = HandMadeLas12();
  absl::StatusOr<PointSet> set = ReadLas(original);
  ASSERT_TRUE(set.ok());
  absl::StatusOr<std::string> written = WritePointBuffer(*set, PointFormat::kLas);
  ASSERT_TRUE(written.ok()) << written.status();
  // Same header layout, VLR and point records byte for byte (bounds and counts aside).
  EXPECT_EQ(written->size(), original.size());
  EXPECT_EQ(written->substr(227), original.substr(227));
  absl::StatusOr<PointSet> back = ReadLas(*written);
  ASSERT_TRUE(back.ok()) << back.status();
  ExpectSameCloud(*set, *back, 0.0);
  EXPECT_EQ(back->metadata(), set->metadata());
}

// A cloud with all LAS 1.4 PDF 8 fields, written and read back.
TEST(LasTest, Format8RoundTripWithExtendedFields) {
  PointSet set(Eigen::Vector3d(637000.0, 850000.0, 100.0));
  set.EnableColors();
  const struct {
    const char* name;
    ScalarType type;
    double value;
  } fields[] = {
      {"intensity", ScalarType::kUInt16, 65535},
      {"return_number", ScalarType::kUInt8, 11},
      {"number_of_returns", ScalarType::kUInt8, 15},
      {"classification", ScalarType::kUInt8, 200},
      {"synthetic", ScalarType::kUInt8, 1},
      {"key_point", ScalarType::kUInt8, 0},
      {"withheld", ScalarType::kUInt8, 1},
      {"overlap", ScalarType::kUInt8, 1},
      {"scanner_channel", ScalarType::kUInt8, 3},
      {"scan_direction_flag", ScalarType::kUInt8, 1},
      {"edge_of_flight_line", ScalarType::kUInt8, 1},
      {"user_data", ScalarType::kUInt8, 99},
      {"scan_angle", ScalarType::kInt16, -15000},
      {"point_source_id", ScalarType::kUInt16, 17},
      {"gps_time", ScalarType::kFloat64, 2.5e8},
      {"red", ScalarType::kUInt16, 65535},
      {"green", ScalarType::kUInt16, 256},
      {"blue", ScalarType::kUInt16, 0},
      {"nir", ScalarType::kUInt16, 1234},
  };
  for (const auto& f : fields) ASSERT_TRUE(set.AddAttribute({f.name, f.type}).ok());
  for (int i = 0; i < 10; ++i) {
    const Slot s = set.Add(Eigen::Vector3f(0.125f * i, -0.5f * i, 0.25f));
    for (std::size_t a = 0; a < std::size(fields); ++a) {
      set.mutable_attribute(static_cast<int>(a))[s] = fields[a].value;
    }
    set.mutable_colors()[s] = Rgba{255, 1, 0, 255};
  }
  set.metadata()["las.version"] = "1.4";
  set.metadata()["las.point_format"] = "8";
  set.metadata()["las.scale"] = "0.001 0.001 0.001";
  set.metadata()["las.offset"] = "637000 850000 0";
  absl::StatusOr<std::string> bytes = WritePointBuffer(set, PointFormat::kLas);
  ASSERT_TRUE(bytes.ok()) << bytes.status();
  ReadReport report;
  absl::StatusOr<PointSet> back = ReadLas(*bytes, &report);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(report.format_detail, "las 1.4 pdf 8");
  ASSERT_EQ(back->size(), set.size());
  for (const auto& f : fields) {
    EXPECT_EQ(Attr(*back, f.name, 9), f.value) << f.name;
    EXPECT_EQ(back->attributes()[back->FindAttribute(f.name)].type, f.type) << f.name;
  }
  EXPECT_EQ(back->colors()[3], (Rgba{255, 1, 0, 255}));
  for (Slot s = 0; s < set.size(); ++s) {
    EXPECT_LE((set.ToWorld(set.positions()[s]) - back->ToWorld(back->positions()[s]))
                  .cwiseAbs()
                  .maxCoeff(),
              0.0005);
  }
}

TEST(LasTest, DefaultsForSetsWithoutLasMetadata) {
  testing_io::CloudOptions o;
  o.attributes = false;
  o.normals = false;
  o.origin = Eigen::Vector3d(10.0, 20.0, 30.0);
  PointSet plain = testing_io::MakeCloud(o);
  WriteReport written;
  absl::StatusOr<std::string> bytes =
      WritePointBuffer(plain, PointFormat::kLas, {}, nullptr, &written);
  ASSERT_TRUE(bytes.ok());
  ReadReport report;
  absl::StatusOr<PointSet> back = ReadLas(*bytes, &report);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(report.format_detail, "las 1.2 pdf 2");
  // 200 points in a cube of side 2: a median spacing of about 0.2, so a scale of 1e-4 (a
  // thousandth of it, as a power of ten) and the rounded centre of the data as offset.
  ASSERT_TRUE(written.las.has_value());
  EXPECT_EQ(written.las->scale, Eigen::Vector3d(1e-4, 1e-4, 1e-4));
  EXPECT_EQ(back->metadata().at("las.scale"), "1e-04 1e-04 1e-04");
  EXPECT_EQ(back->metadata().at("las.offset"), "10 20 30");
  // Colours went out as c * 257 and come back exactly.
  for (Slot s = 0; s < plain.size(); ++s) {
    ASSERT_EQ(back->colors()[s], plain.colors()[s]);
    ASSERT_LE((plain.ToWorld(plain.positions()[s]) - back->ToWorld(back->positions()[s]))
                  .cwiseAbs()
                  .maxCoeff(),
              0.5e-4 + 1e-9);
  }
  o.colors = false;
  absl::StatusOr<std::string> grey = WritePointBuffer(testing_io::MakeCloud(o), PointFormat::kLas);
  ASSERT_TRUE(grey.ok());
  ASSERT_TRUE(ReadLas(*grey, &report).ok());
  EXPECT_EQ(report.format_detail, "las 1.2 pdf 0");
}

TEST(LasTest, BadInputNamesOffsetAndProblem) {
  const std::string good = HandMadeLas12();
  EXPECT_TRUE(ErrorMentions(ReadLas(good.substr(0, 100)).status(),
                            absl::StatusCode::kInvalidArgument, {"test.las", "inside the header"}));
  EXPECT_TRUE(ErrorMentions(ReadLas(good.substr(0, good.size() - 5)).status(),
                            absl::StatusCode::kInvalidArgument,
                            {"test.las", "byte 297", "2 points of 34 bytes"}));
  EXPECT_TRUE(ErrorMentions(ReadLas(HandMadeLas12(300'000'000u)).status(),
                            absl::StatusCode::kInvalidArgument, {"test.las", "300000000 points"}));
  ReadOptions small;
  small.limits.max_points = 1;
  EXPECT_TRUE(ErrorMentions(ReadLas(good, nullptr, small).status(),
                            absl::StatusCode::kResourceExhausted, {"test.las", "limit"}));
  std::string laz = good;
  laz[104] = static_cast<char>(3 | 0x80);
  EXPECT_TRUE(ErrorMentions(ReadLas(laz).status(), absl::StatusCode::kInvalidArgument,
                            {"test.las", "byte 104", "LAZ"}));
  std::string waveform = good;
  waveform[104] = 4;
  EXPECT_TRUE(ErrorMentions(ReadLas(waveform).status(), absl::StatusCode::kInvalidArgument,
                            {"byte 104", "format 4"}));
  std::string bad_vlr = good;
  const std::uint16_t huge = 60000;
  std::memcpy(bad_vlr.data() + 227 + 20, &huge, 2);
  EXPECT_TRUE(ErrorMentions(ReadLas(bad_vlr).status(), absl::StatusCode::kInvalidArgument,
                            {"byte 227", "variable length record 0"}));
  std::string zero_scale = good;
  const double zero = 0.0;
  std::memcpy(zero_scale.data() + 139, &zero, 8);
  EXPECT_TRUE(ErrorMentions(ReadLas(zero_scale).status(), absl::StatusCode::kInvalidArgument,
                            {"byte 139", "scale"}));
  EXPECT_TRUE(
      ErrorMentions(ReadLas("LASX").status(), absl::StatusCode::kInvalidArgument, {"signature"}));
}

}  // namespace
}  // namespace scanclean
