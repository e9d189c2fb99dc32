#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <string>
#include <vector>

#include "client/render/image.h"
#include "client/render/splat_renderer.h"
#include "server/core/sample_scan.h"

namespace scanclean::render {
namespace {

PointSet Sphere(std::size_t n, bool normals) {
  SampleScanOptions o;
  o.points = n;
  o.normals = normals;
  o.colors = false;
  absl::StatusOr<PointSet> set = MakeSampleScan(o);
  EXPECT_TRUE(set.ok());
  return *std::move(set);
}

double CoveredShare(const Image& image, Rgba background) {
  std::size_t covered = 0;
  for (int y = 0; y < image.height; ++y) {
    for (int x = 0; x < image.width; ++x) covered += image.At(x, y) == background ? 0 : 1;
  }
  return static_cast<double>(covered) / (static_cast<double>(image.width) * image.height);
}

TEST(SplatRendererTest, SphereCoversADiscOfTheProjectedRadius) {
  const PointSet sphere = Sphere(60000, true);
  for (const char* view : {"front", "top", "iso", "30,-20"}) {
    RenderOptions o;
    o.width = 400;
    o.height = 300;
    o.view = *ParseView(view);
    // Frame the sphere itself (not its bounding box, whose corners reach further in oblique
    // views): a cube of side 2 seen face-on.
    o.fit_bounds = Eigen::AlignedBox3d(Eigen::Vector3d(-1, -1, -1), Eigen::Vector3d(1, 1, 1));
    RenderStats stats;
    absl::StatusOr<Image> image = RenderPoints(sphere, o, {}, &stats);
    ASSERT_TRUE(image.ok()) << image.status();
    EXPECT_EQ(image->width, 400);
    EXPECT_EQ(image->height, 300);
    // Radius in pixels: the cube's projected half extent along the screen axes sets the scale.
    const Eigen::AlignedBox3d& box = *o.fit_bounds;
    const double az = o.view.azimuth_deg * std::numbers::pi / 180,
                 el = o.view.elevation_deg * std::numbers::pi / 180;
    const Eigen::Vector3d toward(std::sin(az) * std::cos(el), -std::cos(az) * std::cos(el),
                                 std::sin(el));
    const Eigen::Vector3d right(std::cos(az), std::sin(az), 0);
    const Eigen::Vector3d up = toward.cross(right).normalized();
    double reach_r = 0, reach_u = 0;
    for (int c = 0; c < 8; ++c) {
      const Eigen::Vector3d q = box.corner(static_cast<Eigen::AlignedBox3d::CornerType>(c));
      reach_r = std::max(reach_r, std::abs(q.dot(right)));
      reach_u = std::max(reach_u, std::abs(q.dot(up)));
    }
    const double scale = std::min(400 * 0.92 / (2 * reach_r), 300 * 0.92 / (2 * reach_u));
    const double expected = std::numbers::pi * scale * scale / (400.0 * 300.0);
    EXPECT_NEAR(CoveredShare(*image, o.background), expected, 0.04 * expected) << view;
    EXPECT_EQ(
        stats.covered_pixels,
        static_cast<std::size_t>(std::lround(CoveredShare(*image, o.background) * 400 * 300)));
    EXPECT_EQ(stats.points, 60000u);
  }
}

PointSet TwoPoints(const Eigen::Vector3f& a, Rgba ca, const Eigen::Vector3f& b, Rgba cb) {
  PointSet set;
  set.EnableColors();
  Slot s = set.Add(a);
  set.mutable_colors()[s] = ca;
  s = set.Add(b);
  set.mutable_colors()[s] = cb;
  return set;
}

TEST(SplatRendererTest, NearSplatOccludesFarSplatInEitherOrder) {
  const Rgba red{255, 0, 0, 255}, blue{0, 0, 255, 255};
  RenderOptions o;
  o.width = 64;
  o.height = 64;
  o.shading = Shading::kFlat;
  o.point_size_px = 4;
  o.fit_bounds = Eigen::AlignedBox3d(Eigen::Vector3d(-1, -1, -1), Eigen::Vector3d(1, 1, 1));
  // Front view: the camera sits at -y, so y = -0.5 is nearer than y = +0.5.
  const Eigen::Vector3f near(0, -0.5f, 0), far(0, 0.5f, 0);
  for (bool near_first : {true, false}) {
    const PointSet set =
        near_first ? TwoPoints(near, red, far, blue) : TwoPoints(far, blue, near, red);
    absl::StatusOr<Image> image = RenderPoints(set, o);
    ASSERT_TRUE(image.ok());
    EXPECT_EQ(image->At(32, 32), red);
    EXPECT_EQ(image->At(30, 33), red);
  }
  // From the back the other point is in front.
  o.view = *ParseView("back");
  absl::StatusOr<Image> image = RenderPoints(TwoPoints(near, red, far, blue), o);
  ASSERT_TRUE(image.ok());
  EXPECT_EQ(image->At(32, 32), blue);
}

TEST(SplatRendererTest, AttributeMapsThroughTheRampOverItsRange) {
  PointSet set;
  int index = -1;
  ASSERT_TRUE(set.AddAttribute({"intensity", ScalarType::kFloat32}, &index).ok());
  const double values[3] = {-2.0, 3.0, 8.0};
  for (int i = 0; i < 3; ++i) {
    const Slot s = set.Add(Eigen::Vector3f(-1.0f + i, 0, 0));
    set.mutable_attribute(index)[s] = values[i];
  }
  RenderOptions o;
  o.width = 120;
  o.height = 40;
  o.shading = Shading::kFlat;
  o.point_size_px = 3;
  o.margin = 0.1;
  o.color_by = *ParseColorBy("attribute:intensity");
  RenderStats stats;
  absl::StatusOr<Image> image = RenderPoints(set, o, {}, &stats);
  ASSERT_TRUE(image.ok()) << image.status();
  EXPECT_EQ(stats.scalar_min, -2.0);
  EXPECT_EQ(stats.scalar_max, 8.0);
  EXPECT_NE(stats.color_note.find("intensity"), std::string::npos);
  // x = -1, 0, 1 map to pixel columns 12, 60, 108 (scale 48 px per unit).
  EXPECT_EQ(image->At(12, 20), ScalarRamp(0.0));
  EXPECT_EQ(image->At(60, 20), ScalarRamp(0.5));
  EXPECT_EQ(image->At(108, 20), ScalarRamp(1.0));
  EXPECT_NE(ScalarRamp(0.0), ScalarRamp(1.0));

  // A fixed range shifts the mapping.
  o.scalar_range = std::make_pair(-2.0, 3.0);
  image = RenderPoints(set, o);
  ASSERT_TRUE(image.ok());
  EXPECT_EQ(image->At(60, 20), ScalarRamp(1.0));

  o.color_by = *ParseColorBy("attribute:missing");
  EXPECT_EQ(RenderPoints(set, o).status().code(), absl::StatusCode::kInvalidArgument);

  // A bare attribute name colours exactly like attribute:NAME.
  o.color_by = *ParseColorBy("intensity");
  EXPECT_EQ(o.color_by.kind, ColorBy::Kind::kAttribute);
  absl::StatusOr<Image> bare = RenderPoints(set, o);
  ASSERT_TRUE(bare.ok()) << bare.status();
  EXPECT_EQ(bare->At(12, 20), image->At(12, 20));
  EXPECT_EQ(bare->At(60, 20), image->At(60, 20));
  EXPECT_EQ(bare->At(108, 20), image->At(108, 20));

  // A bare name that is neither a colouring nor an attribute names both kinds of choice.
  o.color_by = *ParseColorBy("plaid");
  const absl::Status missing = RenderPoints(set, o).status();
  EXPECT_EQ(missing.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(missing.message().find("'plaid'"), absl::string_view::npos) << missing;
  EXPECT_NE(missing.message().find("height"), absl::string_view::npos) << missing;
  EXPECT_NE(missing.message().find("intensity"), absl::string_view::npos) << missing;
}

TEST(SplatRendererTest, SelectedPointsAreHighlighted) {
  PointSet set;
  set.Add(Eigen::Vector3f(-1, 0, 0));
  set.Add(Eigen::Vector3f(1, 0, 0));
  RenderOptions o;
  o.width = 100;
  o.height = 20;
  o.margin = 0.0;
  o.shading = Shading::kFlat;
  o.point_size_px = 2;
  o.color_by = *ParseColorBy("selection");
  const PointId selected[] = {1};
  absl::StatusOr<Image> image = RenderPoints(set, o, selected);
  ASSERT_TRUE(image.ok());
  EXPECT_EQ(image->At(99, 10), o.selection_color);
  EXPECT_NE(image->At(0, 10), o.selection_color);
  EXPECT_NE(image->At(0, 10), o.background);
}

TEST(SplatRendererTest, LambertShadingDarkensGrazingNormals) {
  PointSet set;
  set.EnableNormals();
  Slot s = set.Add(Eigen::Vector3f(-1, 0, 0));
  set.mutable_normals()[s] = Eigen::Vector3f(0, -1, 0);  // faces the front camera
  s = set.Add(Eigen::Vector3f(1, 0, 0));
  set.mutable_normals()[s] = Eigen::Vector3f(1, 0, 0);  // grazing
  RenderOptions o;
  o.width = 100;
  o.height = 20;
  o.margin = 0.0;
  o.point_size_px = 2;
  o.color_by = *ParseColorBy("height");
  absl::StatusOr<Image> image = RenderPoints(set, o);
  ASSERT_TRUE(image.ok());
  const Rgba lit = image->At(0, 10), dim = image->At(99, 10);
  EXPECT_GT(lit.r + lit.g + lit.b, dim.r + dim.g + dim.b);
}

TEST(SplatRendererTest, RadiusColumnSetsTheSplatSize) {
  PointSet set;
  set.EnableRadii();
  const Slot s = set.Add(Eigen::Vector3f(0, 0, 0));
  set.mutable_radii()[s] = 0.1f;
  RenderOptions o;
  o.width = 200;
  o.height = 200;
  o.margin = 0.0;
  o.fit_bounds = Eigen::AlignedBox3d(Eigen::Vector3d(-1, -1, -1), Eigen::Vector3d(1, 1, 1));
  RenderStats stats;
  absl::StatusOr<Image> image = RenderPoints(set, o, {}, &stats);
  ASSERT_TRUE(image.ok());
  // 100 px per unit: a disc of radius 10 px.
  EXPECT_NEAR(static_cast<double>(stats.covered_pixels), std::numbers::pi * 100, 20);
  EXPECT_DOUBLE_EQ(stats.splat_radius_px, 10.0);
}

TEST(SplatRendererTest, PerspectiveViewStillFramesTheSphere) {
  const PointSet sphere = Sphere(20000, false);
  RenderOptions o;
  o.width = 200;
  o.height = 200;
  o.view.perspective = true;
  absl::StatusOr<Image> image = RenderPoints(sphere, o);
  ASSERT_TRUE(image.ok());
  const double share = CoveredShare(*image, o.background);
  EXPECT_GT(share, 0.2);
  EXPECT_LT(share, std::numbers::pi / 4);
  EXPECT_EQ(image->At(0, 0), o.background);
  EXPECT_NE(image->At(100, 100), o.background);
}

TEST(SplatRendererTest, EmptySetGivesABackgroundImage) {
  RenderOptions o;
  o.width = 16;
  o.height = 8;
  absl::StatusOr<Image> image = RenderPoints(PointSet(), o);
  ASSERT_TRUE(image.ok());
  EXPECT_EQ(CoveredShare(*image, o.background), 0.0);
}

TEST(SplatRendererTest, ParsersRejectNonsense) {
  EXPECT_TRUE(ParseView("iso").ok());
  EXPECT_EQ(ParseView("45,10")->azimuth_deg, 45);
  EXPECT_FALSE(ParseView("sideways").ok());
  EXPECT_FALSE(ParseView("10,95").ok());
  EXPECT_EQ(*ParseSize("640x480"), std::make_pair(640, 480));
  EXPECT_FALSE(ParseSize("640").ok());
  EXPECT_FALSE(ParseSize("0x10").ok());
  EXPECT_EQ(ParseColorBy("attribute:intensity")->attribute, "intensity");
  EXPECT_FALSE(ParseColorBy("attribute:").ok());
  // Built-in colourings win over attributes of the same name; bare names parse as attributes.
  EXPECT_EQ(ParseColorBy("height")->kind, ColorBy::Kind::kHeight);
  EXPECT_EQ(ParseColorBy("outlier_score")->kind, ColorBy::Kind::kAttribute);
  EXPECT_EQ(ParseColorBy("outlier_score")->attribute, "outlier_score");
  EXPECT_TRUE(ParseColorBy("outlier_score")->bare_name);
  EXPECT_FALSE(ParseColorBy("attribute:outlier_score")->bare_name);
  EXPECT_FALSE(ParseColorBy("").ok());
  EXPECT_FALSE(ParseColorBy("plaid:stripes").ok());
  EXPECT_FALSE(ParseColorBy("two words").ok());
  EXPECT_FALSE(ParseShading("phong").ok());
  EXPECT_FALSE(ParseUpAxis("x").ok());
}

std::string TempPath(const std::string& name) {
  return (std::filesystem::temp_directory_path() /
          (name + "-" + std::to_string(::testing::UnitTest::GetInstance()->random_seed()) + ".png"))
      .string();
}

TEST(PngTest, WrittenFileHasAValidHeaderAndReadsBack) {
  Image image(37, 21, Rgba{10, 20, 30, 255});
  image.Set(5, 7, Rgba{200, 100, 50, 255});
  const std::string path = TempPath("scanclean-png-test");
  ASSERT_TRUE(WritePng(image, path).ok());
  std::ifstream in(path, std::ios::binary);
  std::vector<unsigned char> bytes((std::istreambuf_iterator<char>(in)),
                                   std::istreambuf_iterator<char>());
  ASSERT_GE(bytes.size(), 24u);
  const unsigned char signature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  EXPECT_TRUE(std::equal(signature, signature + 8, bytes.begin()));
  EXPECT_EQ(std::string(bytes.begin() + 12, bytes.begin() + 16), "IHDR");
  auto be32 = [&](int at) {
    return (bytes[at] << 24) | (bytes[at + 1] << 16) | (bytes[at + 2] << 8) | bytes[at + 3];
  };
  EXPECT_EQ(be32(16), 37);
  EXPECT_EQ(be32(20), 21);
  absl::StatusOr<Image> back = ReadPng(path);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->width, 37);
  EXPECT_EQ(back->height, 21);
  EXPECT_EQ(back->rgb, image.rgb);
  std::filesystem::remove(path);
  EXPECT_FALSE(ReadPng(path).ok());
  EXPECT_FALSE(WritePng(image, "/nonexistent-dir/x.png").ok());
}

TEST(ComposeTest, PanelsSitSideBySideUnderTheirCaptions) {
  const Rgba white{255, 255, 255, 255};
  const Image a(30, 20, Rgba{255, 0, 0, 255});
  const Image b(40, 10, Rgba{0, 0, 255, 255});
  const Image out = ComposeSideBySide({a, b}, {"BEFORE", "AFTER"}, white, 4);
  EXPECT_EQ(out.width, 4 + 30 + 4 + 40 + 4);
  const int bar = 7 * 2 + 12;
  EXPECT_EQ(out.height, 20 + bar + 8);
  EXPECT_EQ(out.At(4, 4 + bar), a.At(0, 0));
  EXPECT_EQ(out.At(38, 4 + bar), b.At(0, 0));
  EXPECT_EQ(out.At(38, 4 + bar + 15), white);  // below the shorter panel
  int ink = 0;
  for (int y = 0; y < bar; ++y) {
    for (int x = 0; x < out.width; ++x) ink += out.At(x, y) == white ? 0 : 1;
  }
  EXPECT_GT(ink, 50);
  EXPECT_EQ(ComposeSideBySide({a}, {""}, white, 0).height, 20);
  EXPECT_EQ(TextWidth("AB", 1), 11);
}

}  // namespace
}  // namespace scanclean::render
