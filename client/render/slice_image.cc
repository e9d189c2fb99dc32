#include "client/render/slice_image.h"

#include <algorithm>
#include <cmath>

namespace scanclean::render {
namespace {

constexpr Rgba kUnknownGrey{165, 165, 170, 255};
constexpr Rgba kZeroSet{0, 0, 0, 255};

std::uint8_t Mix(std::uint8_t a, std::uint8_t b, double t) {
  return static_cast<std::uint8_t>(std::lround(a + t * (static_cast<double>(b) - a)));
}

Rgba Lighter(Rgba c, double t) {
  return Rgba{Mix(c.r, 255, t), Mix(c.g, 255, t), Mix(c.b, 255, t), 255};
}

}  // namespace

Rgba DivergingRamp(double t) {
  if (!std::isfinite(t)) t = 0.0;
  t = std::clamp(t, -1.0, 1.0);
  constexpr Rgba kBlue{40, 70, 190, 255}, kRed{200, 45, 40, 255}, kWhite{255, 255, 255, 255};
  const Rgba end = t < 0.0 ? kBlue : kRed;
  const double f = std::abs(t);
  return Rgba{Mix(kWhite.r, end.r, f), Mix(kWhite.g, end.g, f), Mix(kWhite.b, end.b, f), 255};
}

Image RenderDistanceSlice(const DistanceSlice& slice, const SliceStyle& style) {
  const int ppv = std::clamp(style.pixels_per_voxel, 1, 64);
  const int w = std::max(0, slice.width), h = std::max(0, slice.height);
  Image image(std::max(1, w * ppv), std::max(1, h * ppv), style.background);
  if (w == 0 || h == 0 || slice.values.size() != static_cast<std::size_t>(w) * h ||
      slice.state.size() != slice.values.size()) {
    return image;
  }
  const float band = slice.band > 0.0f && std::isfinite(slice.band) ? slice.band : 1.0f;
  auto at = [&](int x, int y) { return static_cast<std::size_t>(y) * w + x; };
  // Voxel colours; image row 0 is the slice's top row.
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const std::size_t i = at(x, y);
      Rgba c = style.background;
      if (slice.state[i] == 1) {
        c = DivergingRamp(slice.values[i] / band);
      } else if (slice.state[i] == 2) {
        c = style.unknown_values ? Lighter(DivergingRamp(slice.values[i] / band), 0.45)
                                 : kUnknownGrey;
      }
      for (int py = 0; py < ppv; ++py) {
        for (int px = 0; px < ppv; ++px) image.Set(x * ppv + px, (h - 1 - y) * ppv + py, c);
      }
    }
  }
  // The zero set: where the bilinear interpolation between four voxel centres of the volume
  // (the unknown ones only when their values are shown) changes sign between adjacent pixels.
  auto usable = [&](int x, int y) {
    const std::uint8_t s = slice.state[at(x, y)];
    return s == 1 || (s == 2 && style.unknown_values);
  };
  const int iw = w * ppv, ih = h * ppv;
  std::vector<float> f(static_cast<std::size_t>(iw) * ih, 0.0f);
  std::vector<std::uint8_t> defined(f.size(), 0);
  for (int py = 0; py < ih; ++py) {
    // Pixel centres in voxel units, voxel centres at integers.
    const double vy = (ih - 1 - py + 0.5) / ppv - 0.5;
    const int y0 = static_cast<int>(std::floor(vy));
    const double ty = vy - y0;
    for (int px = 0; px < iw; ++px) {
      const double vx = (px + 0.5) / ppv - 0.5;
      const int x0 = static_cast<int>(std::floor(vx));
      const double tx = vx - x0;
      if (x0 < 0 || y0 < 0 || x0 + 1 >= w || y0 + 1 >= h) continue;
      if (!usable(x0, y0) || !usable(x0 + 1, y0) || !usable(x0, y0 + 1) ||
          !usable(x0 + 1, y0 + 1)) {
        continue;
      }
      const double v0 = slice.values[at(x0, y0)] * (1 - tx) + slice.values[at(x0 + 1, y0)] * tx;
      const double v1 =
          slice.values[at(x0, y0 + 1)] * (1 - tx) + slice.values[at(x0 + 1, y0 + 1)] * tx;
      const std::size_t k = static_cast<std::size_t>(py) * iw + px;
      f[k] = static_cast<float>(v0 * (1 - ty) + v1 * ty);
      defined[k] = 1;
    }
  }
  for (int py = 0; py < ih; ++py) {
    for (int px = 0; px < iw; ++px) {
      const std::size_t k = static_cast<std::size_t>(py) * iw + px;
      if (defined[k] == 0) continue;
      const bool right = px + 1 < iw && defined[k + 1] != 0 && (f[k] < 0) != (f[k + 1] < 0);
      const bool below = py + 1 < ih && defined[k + iw] != 0 && (f[k] < 0) != (f[k + iw] < 0);
      if (right || below) image.Set(px, py, kZeroSet);
    }
  }
  return image;
}

}  // namespace scanclean::render
