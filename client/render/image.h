// RGB images, PNG files and side-by-side composition for the splat renderer.
#ifndef SCANCLEAN_CLIENT_RENDER_IMAGE_H_
#define SCANCLEAN_CLIENT_RENDER_IMAGE_H_

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/types.h"

namespace scanclean::render {

// 8-bit RGB, rows top to bottom, no padding.
struct Image {
  int width = 0;
  int height = 0;
  std::vector<std::uint8_t> rgb;  // width * height * 3

  Image() = default;
  Image(int w, int h, Rgba fill);
  Rgba At(int x, int y) const {
    const std::uint8_t* p = &rgb[(static_cast<std::size_t>(y) * width + x) * 3];
    return Rgba{p[0], p[1], p[2], 255};
  }
  void Set(int x, int y, Rgba c) {
    std::uint8_t* p = &rgb[(static_cast<std::size_t>(y) * width + x) * 3];
    p[0] = c.r;
    p[1] = c.g;
    p[2] = c.b;
  }
};

// Writes an 8-bit RGB PNG (libpng). Errors name the file.
absl::Status WritePng(const Image& image, const std::string& path);
// Reads any PNG as 8-bit RGB (used by tests and for composing saved panels).
absl::StatusOr<Image> ReadPng(const std::string& path);

// Draws `text` with the built-in 5x7 pixel font at (x, y) (top-left), each font pixel
// `scale` x `scale` image pixels. Letters are drawn upper case; characters the font lacks
// are drawn as blanks. Returns the width drawn.
int DrawText(Image* image, int x, int y, std::string_view text, Rgba color, int scale = 2);
// Width in pixels DrawText would use.
int TextWidth(std::string_view text, int scale = 2);

// Places `panels` left to right on `background`, separated by `gap` pixels, with an optional
// caption above each (empty captions leave no bar when all are empty). Panels of different
// heights are top-aligned.
Image ComposeSideBySide(const std::vector<Image>& panels, const std::vector<std::string>& captions,
                        Rgba background, int gap = 8);

}  // namespace scanclean::render

#endif  // SCANCLEAN_CLIENT_RENDER_IMAGE_H_
