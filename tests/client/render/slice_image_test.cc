#include "client/render/slice_image.h"

#include <gtest/gtest.h>

#include <cmath>

namespace scanclean::render {
namespace {

// A 20 x 12 slice of the field y - 5.3 (zero between rows 5 and 6): the band |v| <= 2 known,
// the rest unknown, the left column outside the volume.
DistanceSlice Plane() {
  DistanceSlice s;
  s.width = 20;
  s.height = 12;
  s.band = 2.0f;
  for (int y = 0; y < s.height; ++y) {
    for (int x = 0; x < s.width; ++x) {
      const float v = static_cast<float>(y) - 5.3f;
      s.values.push_back(v);
      s.state.push_back(x == 0 ? 0 : (std::abs(v) <= 2.0f ? 1 : 2));
    }
  }
  return s;
}

TEST(SliceImageTest, SignsColoursAndTheZeroSet) {
  const DistanceSlice s = Plane();
  SliceStyle style;
  style.pixels_per_voxel = 4;
  const Image image = RenderDistanceSlice(s, style);
  ASSERT_EQ(image.width, 80);
  ASSERT_EQ(image.height, 48);
  // Image row 0 is the top of the slice (positive, red); voxel row 0 is at the bottom.
  auto pixel = [&](int vx, int vy) { return image.At(vx * 4 + 2, (s.height - 1 - vy) * 4 + 2); };
  const Rgba above = pixel(10, 7), below = pixel(10, 4);
  EXPECT_GT(above.r, above.b);               // outside: red
  EXPECT_GT(below.b, below.r);               // inside: blue
  EXPECT_EQ(pixel(0, 7), style.background);  // not in the volume
  // The zero set, between voxel rows 5 and 6 (0.3 of the way), is black in every inner column.
  int black_rows = 0;
  for (int py = 0; py < image.height; ++py) {
    if (image.At(40, py) == Rgba{0, 0, 0, 255}) ++black_rows;
  }
  EXPECT_GE(black_rows, 1);
  EXPECT_LE(black_rows, 2);
  const int zero_row = static_cast<int>(std::lround((s.height - 0.5 - 5.3) * 4 - 0.5));
  EXPECT_EQ(image.At(40, zero_row), (Rgba{0, 0, 0, 255}));
}

TEST(SliceImageTest, UnknownVoxelsGreyBeforeTheDiffusion) {
  const DistanceSlice s = Plane();
  SliceStyle before;
  before.unknown_values = false;
  const Image grey = RenderDistanceSlice(s, before);
  const Image shown = RenderDistanceSlice(s, {});
  const int x = 10 * 6 + 3, y = (s.height - 1 - 10) * 6 + 3;  // voxel (10, 10): unknown
  const Rgba g = grey.At(x, y), c = shown.At(x, y);
  EXPECT_EQ(g.r, g.g);
  EXPECT_GT(c.r, c.b);  // its value (positive) shown, lighter than the band's red
  EXPECT_GT(c.g, 100);
}

TEST(SliceImageTest, MalformedSliceGivesABackgroundImage) {
  DistanceSlice s;
  s.width = 3;
  s.height = 2;
  const Image image = RenderDistanceSlice(s, {});
  EXPECT_EQ(image.width, 18);
  EXPECT_EQ(image.At(0, 0), SliceStyle{}.background);
  EXPECT_EQ(DivergingRamp(0.0), (Rgba{255, 255, 255, 255}));
}

}  // namespace
}  // namespace scanclean::render
