// What other programs, and scanclean itself, can read back from what the writers produce:
// one name per column, a 16-bit colour stored once at full precision, LAS coordinates that
// keep distinct points distinct, positions that keep their source's precision, and the file
// errors and warnings a user sees.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <vector>

#include "absl/strings/str_split.h"
#include "server/core/io/point_file.h"
#include "tests/core/io/io_test_util.h"

namespace scanclean {
namespace {

using testing_io::Bytes;
using testing_io::ErrorMentions;
using testing_io::MakeCloud;

// A LAS-like session: an 8-bit colour column and the 16-bit values as uint16 attributes red,
// green, blue (how the LAS reader keeps them), far from the origin.
PointSet MakeWideColorCloud(bool sixteen_bit_range) {
  testing_io::CloudOptions o;
  o.normals = false;
  o.points = 64;
  o.origin = Eigen::Vector3d(637000.0, 849000.0, 400.0);
  PointSet set = MakeCloud(o);
  int channel[3];
  const char* names[3] = {"red", "green", "blue"};
  for (int c = 0; c < 3; ++c) {
    EXPECT_TRUE(set.AddAttribute({names[c], ScalarType::kUInt16}, &channel[c]).ok());
  }
  for (Slot s = 0; s < set.slot_count(); ++s) {
    const Rgba col = set.colors()[s];
    const std::uint8_t v[3] = {col.r, col.g, col.b};
    for (int c = 0; c < 3; ++c) {
      // Full 16-bit values whose low byte is not the high byte (so c * 257 is wrong), or
      // 8-bit values in 16-bit fields (autzen_trim.las).
      set.mutable_attribute(channel[c])[s] = sixteen_bit_range ? v[c] * 256.0 + (s % 200) : v[c];
    }
  }
  return set;
}

// The names of the vertex properties of a PLY header.
std::vector<std::string> PlyPropertyNames(const std::string& bytes) {
  std::vector<std::string> names;
  const std::string header = bytes.substr(0, bytes.find("end_header"));
  for (absl::string_view line : absl::StrSplit(header, '\n')) {
    std::vector<std::string> words = absl::StrSplit(line, ' ', absl::SkipEmpty());
    if (words.size() == 3 && words[0] == "property") names.push_back(words[2]);
  }
  return names;
}

std::string PlyPropertyType(const std::string& bytes, const std::string& name) {
  const std::string header = bytes.substr(0, bytes.find("end_header"));
  for (absl::string_view line : absl::StrSplit(header, '\n')) {
    std::vector<std::string> words = absl::StrSplit(line, ' ', absl::SkipEmpty());
    if (words.size() == 3 && words[0] == "property" && words[2] == name) return words[1];
  }
  return "";
}

bool AllUnique(const std::vector<std::string>& names) {
  return std::set<std::string>(names.begin(), names.end()).size() == names.size();
}

TEST(InteropTest, PlyWritesASixteenBitColourOnceAsUshortAndReadsItBack) {
  for (bool sixteen : {true, false}) {
    const PointSet cloud = MakeWideColorCloud(sixteen);
    for (bool binary : {true, false}) {
      WriteOptions w;
      w.binary = binary;
      absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, PointFormat::kPly, w);
      ASSERT_TRUE(bytes.ok()) << bytes.status();
      const std::vector<std::string> names = PlyPropertyNames(*bytes);
      EXPECT_TRUE(AllUnique(names)) << bytes->substr(0, bytes->find("end_header"));
      EXPECT_EQ(PlyPropertyType(*bytes, "red"), "ushort");
      absl::StatusOr<PointSet> back = ReadPointBuffer(Bytes(*bytes), "x.ply");
      ASSERT_TRUE(back.ok()) << back.status();
      // The same schema (colour column + uint16 red green blue) and the same values.
      testing_io::ExpectSameCloud(cloud, *back, 1e-9);
    }
  }
}

TEST(InteropTest, UshortPlyColourIsNarrowedOnlyWhenItUsesTheSixteenBitRange) {
  const std::string wide =
      "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
      "property float z\nproperty ushort red\nproperty ushort green\nproperty ushort blue\n"
      "end_header\n0 0 0 65535 32768 256\n1 0 0 0 255 1000\n";
  absl::StatusOr<PointSet> set = ReadPointBuffer(Bytes(wide), "w.ply");
  ASSERT_TRUE(set.ok()) << set.status();
  ASSERT_TRUE(set->has_colors());
  EXPECT_EQ(set->colors()[0], (Rgba{255, 128, 1, 255}));
  EXPECT_EQ(set->colors()[1], (Rgba{0, 0, 3, 255}));
  const int red = set->FindAttribute("red");
  ASSERT_GE(red, 0);
  EXPECT_EQ(set->attributes()[red].type, ScalarType::kUInt16);
  EXPECT_EQ(set->attribute(red)[0], 65535.0);
  const std::string narrow =
      "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
      "property float z\nproperty ushort red\nproperty ushort green\nproperty ushort blue\n"
      "end_header\n0 0 0 200 100 7\n";
  set = ReadPointBuffer(Bytes(narrow), "n.ply");
  ASSERT_TRUE(set.ok()) << set.status();
  EXPECT_EQ(set->colors()[0], (Rgba{200, 100, 7, 255}));
}

TEST(InteropTest, EveryWriterGivesEveryColumnANameOfItsOwn) {
  // Attributes whose names other columns of the file use get a suffix, in every writer.
  PointSet cloud = MakeCloud();
  ASSERT_TRUE(cloud.AddAttribute({"radius", ScalarType::kFloat32}).ok());  // no radius column
  ASSERT_TRUE(cloud.AddAttribute({"x", ScalarType::kFloat64}).ok());
  ASSERT_TRUE(cloud.AddAttribute({"Red", ScalarType::kFloat64}).ok());
  ASSERT_TRUE(cloud.AddAttribute({"normal_x", ScalarType::kFloat32}).ok());
  absl::StatusOr<std::string> ply = WritePointBuffer(cloud, PointFormat::kPly);
  ASSERT_TRUE(ply.ok());
  EXPECT_TRUE(AllUnique(PlyPropertyNames(*ply)));
  EXPECT_NE(ply->find("property double x_2\n"), std::string::npos);
  absl::StatusOr<std::string> pcd = WritePointBuffer(cloud, PointFormat::kPcd);
  ASSERT_TRUE(pcd.ok());
  const std::string fields =
      pcd->substr(pcd->find("FIELDS"), pcd->find('\n', pcd->find("FIELDS")) - pcd->find("FIELDS"));
  std::vector<std::string> pcd_names = absl::StrSplit(fields, ' ', absl::SkipEmpty());
  EXPECT_TRUE(AllUnique(pcd_names)) << fields;
  EXPECT_NE(fields.find("normal_x_2"), std::string::npos) << fields;
  absl::StatusOr<std::string> xyz = WritePointBuffer(cloud, PointFormat::kXyz);
  ASSERT_TRUE(xyz.ok());
  // Text headers are matched case-insensitively: "Red" clashes with the colour's "red".
  std::vector<std::string> columns = absl::StrSplit(xyz->substr(0, xyz->find('\n')), ' ');
  for (std::string& c : columns) {
    for (char& ch : c) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
  }
  EXPECT_TRUE(AllUnique(columns)) << xyz->substr(0, xyz->find('\n'));
  for (PointFormat f : {PointFormat::kPly, PointFormat::kPcd, PointFormat::kXyz}) {
    absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, f);
    ASSERT_TRUE(bytes.ok());
    absl::StatusOr<PointSet> back =
        ReadPointBuffer(Bytes(*bytes), std::string("n.") + std::string(FormatName(f)));
    ASSERT_TRUE(back.ok()) << FormatName(f) << ": " << back.status();
    EXPECT_EQ(back->size(), cloud.size());
    EXPECT_EQ(back->attributes().size(), cloud.attributes().size()) << FormatName(f);
  }
}

TEST(InteropTest, TextKeepsASixteenBitColourInItsColourColumns) {
  const PointSet cloud = MakeWideColorCloud(/*sixteen_bit_range=*/true);
  absl::StatusOr<std::string> csv = WritePointBuffer(cloud, PointFormat::kXyz);
  ASSERT_TRUE(csv.ok());
  const std::string header = csv->substr(0, csv->find('\n'));
  EXPECT_EQ(header.find("red_2"), std::string::npos) << header;
  absl::StatusOr<PointSet> back = ReadPointBuffer(Bytes(*csv), "w.xyz");
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_TRUE(back->has_colors());
  for (const char* name : {"red", "green", "blue"}) {
    const int a = cloud.FindAttribute(name), b = back->FindAttribute(name);
    ASSERT_GE(b, 0) << name;
    EXPECT_EQ(back->attributes()[b].type, ScalarType::kUInt16);
    for (Slot s = 0; s < cloud.size(); ++s) {
      ASSERT_EQ(cloud.attribute(a)[s], back->attribute(b)[s]);
      ASSERT_EQ(cloud.colors()[s], back->colors()[s]);
    }
  }
}

// A cloud of `n` float32 points spaced `spacing` apart on a jittered grid near the origin,
// like a laser-triangulation range scan (bun000: 0.5 mm spacing in metres).
PointSet MakeFineCloud(std::size_t n, float spacing) {
  PointSet set;
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> jitter(-0.3f, 0.3f);
  const int side = static_cast<int>(std::ceil(std::sqrt(static_cast<double>(n))));
  for (std::size_t i = 0; i < n; ++i) {
    const float x = (static_cast<float>(i % side) + jitter(rng)) * spacing - 0.05f;
    const float y = (static_cast<float>(i / side) + jitter(rng)) * spacing + 0.1f;
    set.Add(Eigen::Vector3f(x, y, 0.01f * std::sin(40.0f * x)));
  }
  return set;
}

std::size_t DistinctPositions(const PointSet& set) {
  std::set<std::array<double, 3>> seen;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    const Eigen::Vector3d w = set.ToWorld(set.positions()[s]);
    seen.insert({w.x(), w.y(), w.z()});
  }
  return seen.size();
}

TEST(InteropTest, LasExportChoosesItsScaleFromTheSpacingAndMergesNoPositions) {
  const PointSet cloud = MakeFineCloud(40000, 0.0005f);
  ASSERT_EQ(DistinctPositions(cloud), cloud.size());
  WriteReport report;
  absl::StatusOr<std::string> bytes =
      WritePointBuffer(cloud, PointFormat::kLas, {}, nullptr, &report);
  ASSERT_TRUE(bytes.ok()) << bytes.status();
  ASSERT_TRUE(report.las.has_value());
  EXPECT_FALSE(report.las->from_source);
  EXPECT_EQ(report.las->merged_positions, 0u);
  // At most a thousandth of the 0.5 mm spacing, a power of ten.
  EXPECT_LE(report.las->scale.x(), 0.0005 / 1000.0);
  EXPECT_DOUBLE_EQ(std::log10(report.las->scale.x()),
                   std::round(std::log10(report.las->scale.x())));
  absl::StatusOr<PointSet> back = ReadPointBuffer(Bytes(*bytes), "b.las");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(DistinctPositions(*back), cloud.size());
  for (Slot s = 0; s < cloud.size(); ++s) {
    ASSERT_LE((cloud.ToWorld(cloud.positions()[s]) - back->ToWorld(back->positions()[s]))
                  .cwiseAbs()
                  .maxCoeff(),
              report.las->scale.x());
  }
}

TEST(InteropTest, LasExportKeepsTheScaleOfALasSourceAndReportsIt) {
  PointSet cloud = MakeFineCloud(1000, 0.5f);
  cloud.metadata()["las.scale"] = "0.01 0.01 0.01";
  cloud.metadata()["las.offset"] = "0 0 0";
  WriteReport report;
  ASSERT_TRUE(WritePointBuffer(cloud, PointFormat::kLas, {}, nullptr, &report).ok());
  ASSERT_TRUE(report.las.has_value());
  EXPECT_TRUE(report.las->from_source);
  EXPECT_EQ(report.las->scale, Eigen::Vector3d(0.01, 0.01, 0.01));
  EXPECT_EQ(report.format_detail, "las 1.2 pdf 0");
}

TEST(InteropTest, LasGridCoordinatesComeBackExactlyInEveryFormat) {
  // A LAS source's world coordinates are offset + scale * integer; the float32 offsets of the
  // set hold them only to ~1e-4 here, so the writers put them back on the grid.
  PointSet set(Eigen::Vector3d(637000.0, 849000.0, 400.0));
  set.metadata()["las.scale"] = "0.01 0.01 0.01";
  set.metadata()["las.offset"] = "0 0 0";
  std::vector<Eigen::Vector3d> world;
  for (int i = 0; i < 50; ++i) {
    const Eigen::Vector3d w(637012.24 + 0.37 * i, 849001.11 - 0.53 * i, 406.05 + 0.01 * i);
    Eigen::Vector3d grid;
    for (int k = 0; k < 3; ++k) grid[k] = std::nearbyint(w[k] / 0.01) * 0.01;
    world.push_back(grid);
    set.Add(set.ToLocal(grid));
  }
  const std::pair<PointFormat, const char*> text_formats[] = {{PointFormat::kPly, "end_header\n"},
                                                              {PointFormat::kPcd, "DATA ascii\n"},
                                                              {PointFormat::kXyz, "\n"}};
  for (const auto& [f, body_after] : text_formats) {
    WriteOptions w;
    w.binary = false;
    absl::StatusOr<std::string> bytes = WritePointBuffer(set, f, w);
    ASSERT_TRUE(bytes.ok());
    const std::string body = bytes->substr(bytes->find(body_after) + std::strlen(body_after));
    std::vector<std::string> lines = absl::StrSplit(body, '\n', absl::SkipEmpty());
    ASSERT_EQ(lines.size(), world.size()) << FormatName(f);
    for (std::size_t i = 0; i < world.size(); ++i) {
      std::vector<std::string> v = absl::StrSplit(lines[i], ' ');
      for (int k = 0; k < 3; ++k) {
        ASSERT_EQ(std::stod(v[k]), world[i][k]) << FormatName(f) << " point " << i;
      }
    }
  }
}

TEST(InteropTest, PositionsAreFloatOnlyWhenFloatHoldsThemExactly) {
  // A float32 source far from zero (samp41-like UTM on float steps) stays float; a point
  // moved off the float grid, or a double source, is written as double.
  PointSet set(Eigen::Vector3d(512345.0, 5401234.0, 300.0));
  set.metadata()["ply.position_type"] = "float32";
  for (int i = 0; i < 20; ++i) set.Add(Eigen::Vector3f(0.03125f * i, 0.5f * i, 0.25f * i));
  absl::StatusOr<std::string> bytes = WritePointBuffer(set, PointFormat::kPly);
  ASSERT_TRUE(bytes.ok());
  EXPECT_EQ(PlyPropertyType(*bytes, "x"), "float");
  set.mutable_positions()[3].x() += 0.001f;
  bytes = WritePointBuffer(set, PointFormat::kPly);
  ASSERT_TRUE(bytes.ok());
  EXPECT_EQ(PlyPropertyType(*bytes, "x"), "double");
  PointSet doubles = set;
  doubles.mutable_positions()[3].x() -= 0.001f;
  doubles.metadata()["ply.position_type"] = "float64";
  bytes = WritePointBuffer(doubles, PointFormat::kPly);
  ASSERT_TRUE(bytes.ok());
  EXPECT_EQ(PlyPropertyType(*bytes, "x"), "double");
}

TEST(InteropTest, TrailingBytesAfterTheDeclaredElementsAreAWarning) {
  PointSet cloud = MakeCloud();
  for (bool binary : {true, false}) {
    WriteOptions w;
    w.binary = binary;
    absl::StatusOr<std::string> bytes = WritePointBuffer(cloud, PointFormat::kPly, w);
    ASSERT_TRUE(bytes.ok());
    ReadReport report;
    ASSERT_TRUE(ReadPointBuffer(Bytes(*bytes), "ok.ply", {}, &report).ok());
    EXPECT_TRUE(report.warnings.empty());
    const std::string longer = *bytes + (binary ? std::string(60, '\x01') : "1 2 3\n");
    absl::StatusOr<PointSet> set = ReadPointBuffer(Bytes(longer), "long.ply", {}, &report);
    ASSERT_TRUE(set.ok()) << set.status();
    EXPECT_EQ(set->size(), cloud.size());
    ASSERT_EQ(report.warnings.size(), 1u);
    EXPECT_NE(report.warnings[0].find("ignored"), std::string::npos) << report.warnings[0];
  }
}

TEST(InteropTest, FilesThatAreNotPointFilesFailWithAClearMessage) {
  const std::filesystem::path dir = testing_io::TempDir("interop_inputs");
  // A directory.
  EXPECT_TRUE(ErrorMentions(ReadPointFile(dir.string()).status(),
                            absl::StatusCode::kInvalidArgument, {"is a directory"}));
  // An empty file, whatever its extension.
  for (const char* name : {"empty.ply", "empty.xyz", "empty.las"}) {
    std::ofstream((dir / name).string()).close();
    EXPECT_TRUE(ErrorMentions(ReadPointFile((dir / name).string()).status(),
                              absl::StatusCode::kInvalidArgument, {"empty"}))
        << name;
  }
  // An unknown extension: text needs its extension; a signature is enough for the others.
  { std::ofstream((dir / "points.foo").string()) << "1 2 3\n"; }
  EXPECT_TRUE(ErrorMentions(ReadPointFile((dir / "points.foo").string()).status(),
                            absl::StatusCode::kInvalidArgument, {"unknown extension '.foo'"}));
  absl::StatusOr<std::string> ply = WritePointBuffer(MakeCloud(), PointFormat::kPly);
  ASSERT_TRUE(ply.ok());
  { std::ofstream((dir / "scan.bin").string(), std::ios::binary) << *ply; }
  EXPECT_TRUE(ReadPointFile((dir / "scan.bin").string()).ok());
  // A header and no points reads as an empty set, with a warning.
  ReadReport report;
  absl::StatusOr<PointSet> none = ReadPointBuffer(Bytes("x y z\n"), "none.xyz", {}, &report);
  ASSERT_TRUE(none.ok());
  EXPECT_TRUE(none->empty());
  ASSERT_EQ(report.warnings.size(), 1u);
  EXPECT_NE(report.warnings[0].find("no points"), std::string::npos);
}

TEST(InteropTest, WriteErrorsCarryTheSystemsReasonAndItsCode) {
  const PointSet cloud = MakeCloud();
  const std::filesystem::path dir = testing_io::TempDir("interop_outputs");
  const std::string missing = (dir / "no-such-dir" / "out.ply").string();
  EXPECT_TRUE(ErrorMentions(WritePointFile(cloud, missing), absl::StatusCode::kNotFound,
                            {"out.ply", "No such file or directory"}));
  EXPECT_TRUE(ErrorMentions(CheckOutputPath(missing), absl::StatusCode::kNotFound,
                            {"No such file or directory"}));
  std::filesystem::create_directories(dir / "taken.ply");
  EXPECT_TRUE(ErrorMentions(WritePointFile(cloud, (dir / "taken.ply").string()),
                            absl::StatusCode::kFailedPrecondition, {"Is a directory"}));
  EXPECT_TRUE(ErrorMentions(CheckOutputPath((dir / "x.jpg").string()),
                            absl::StatusCode::kInvalidArgument, {"unknown output format"}));
  EXPECT_TRUE(CheckOutputPath((dir / "fine.las").string()).ok());
}

}  // namespace
}  // namespace scanclean
