#include "client/render/image.h"

#include <png.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <cstring>

#include "absl/strings/str_cat.h"
#include "server/core/io/file_bytes.h"

namespace scanclean::render {
namespace {

// 5x7 glyphs, one row per byte, bit 4 is the leftmost pixel.
struct Glyph {
  char c;
  std::array<std::uint8_t, 7> rows;
};

constexpr Glyph kGlyphs[] = {
    {'A', {0b01110, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001}},
    {'B', {0b11110, 0b10001, 0b10001, 0b11110, 0b10001, 0b10001, 0b11110}},
    {'C', {0b01110, 0b10001, 0b10000, 0b10000, 0b10000, 0b10001, 0b01110}},
    {'D', {0b11110, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b11110}},
    {'E', {0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b11111}},
    {'F', {0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b10000}},
    {'G', {0b01110, 0b10001, 0b10000, 0b10111, 0b10001, 0b10001, 0b01111}},
    {'H', {0b10001, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001}},
    {'I', {0b01110, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110}},
    {'J', {0b00111, 0b00010, 0b00010, 0b00010, 0b00010, 0b10010, 0b01100}},
    {'K', {0b10001, 0b10010, 0b10100, 0b11000, 0b10100, 0b10010, 0b10001}},
    {'L', {0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b11111}},
    {'M', {0b10001, 0b11011, 0b10101, 0b10101, 0b10001, 0b10001, 0b10001}},
    {'N', {0b10001, 0b10001, 0b11001, 0b10101, 0b10011, 0b10001, 0b10001}},
    {'O', {0b01110, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110}},
    {'P', {0b11110, 0b10001, 0b10001, 0b11110, 0b10000, 0b10000, 0b10000}},
    {'Q', {0b01110, 0b10001, 0b10001, 0b10001, 0b10101, 0b10010, 0b01101}},
    {'R', {0b11110, 0b10001, 0b10001, 0b11110, 0b10100, 0b10010, 0b10001}},
    {'S', {0b01111, 0b10000, 0b10000, 0b01110, 0b00001, 0b00001, 0b11110}},
    {'T', {0b11111, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100}},
    {'U', {0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110}},
    {'V', {0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100}},
    {'W', {0b10001, 0b10001, 0b10001, 0b10101, 0b10101, 0b10101, 0b01010}},
    {'X', {0b10001, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001, 0b10001}},
    {'Y', {0b10001, 0b10001, 0b01010, 0b00100, 0b00100, 0b00100, 0b00100}},
    {'Z', {0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b11111}},
    {'0', {0b01110, 0b10001, 0b10011, 0b10101, 0b11001, 0b10001, 0b01110}},
    {'1', {0b00100, 0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110}},
    {'2', {0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b01000, 0b11111}},
    {'3', {0b11111, 0b00010, 0b00100, 0b00010, 0b00001, 0b10001, 0b01110}},
    {'4', {0b00010, 0b00110, 0b01010, 0b10010, 0b11111, 0b00010, 0b00010}},
    {'5', {0b11111, 0b10000, 0b11110, 0b00001, 0b00001, 0b10001, 0b01110}},
    {'6', {0b00110, 0b01000, 0b10000, 0b11110, 0b10001, 0b10001, 0b01110}},
    {'7', {0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b01000, 0b01000}},
    {'8', {0b01110, 0b10001, 0b10001, 0b01110, 0b10001, 0b10001, 0b01110}},
    {'9', {0b01110, 0b10001, 0b10001, 0b01111, 0b00001, 0b00010, 0b01100}},
    {'.', {0, 0, 0, 0, 0, 0b01100, 0b01100}},
    {',', {0, 0, 0, 0, 0b01100, 0b00100, 0b01000}},
    {':', {0, 0b01100, 0b01100, 0, 0b01100, 0b01100, 0}},
    {'-', {0, 0, 0, 0b11111, 0, 0, 0}},
    {'_', {0, 0, 0, 0, 0, 0, 0b11111}},
    {'(', {0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0b00100, 0b00010}},
    {')', {0b01000, 0b00100, 0b00010, 0b00010, 0b00010, 0b00100, 0b01000}},
    {'/', {0b00001, 0b00010, 0b00010, 0b00100, 0b01000, 0b01000, 0b10000}},
    {'%', {0b11000, 0b11001, 0b00010, 0b00100, 0b01000, 0b10011, 0b00011}},
    {'=', {0, 0, 0b11111, 0, 0b11111, 0, 0}},
    {'+', {0, 0b00100, 0b00100, 0b11111, 0b00100, 0b00100, 0}},
};

const Glyph* FindGlyph(char c) {
  const char upper = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  for (const Glyph& g : kGlyphs) {
    if (g.c == upper) return &g;
  }
  return nullptr;
}

constexpr int kGlyphAdvance = 6;  // 5 pixels and one of spacing
constexpr int kGlyphHeight = 7;

}  // namespace

Image::Image(int w, int h, Rgba fill) : width(w), height(h) {
  rgb.resize(static_cast<std::size_t>(w) * h * 3);
  for (std::size_t i = 0; i < rgb.size(); i += 3) {
    rgb[i] = fill.r;
    rgb[i + 1] = fill.g;
    rgb[i + 2] = fill.b;
  }
}

absl::Status WritePng(const Image& image, const std::string& path) {
  if (image.width <= 0 || image.height <= 0 ||
      image.rgb.size() != static_cast<std::size_t>(image.width) * image.height * 3) {
    return absl::InvalidArgumentError(absl::StrCat("png '", path, "': empty or malformed image"));
  }
  png_image png;
  std::memset(&png, 0, sizeof(png));
  png.version = PNG_IMAGE_VERSION;
  png.width = static_cast<png_uint_32>(image.width);
  png.height = static_cast<png_uint_32>(image.height);
  png.format = PNG_FORMAT_RGB;
  // Encoded in memory and written by the one file writer, so that a bad path fails the way
  // every other output does (the errno text, NOT_FOUND for a missing directory, ...).
  png_alloc_size_t size = 0;
  if (png_image_write_to_memory(&png, nullptr, &size, 0, image.rgb.data(), image.width * 3,
                                nullptr) == 0) {
    const std::string message = png.message;
    png_image_free(&png);
    return absl::InternalError(absl::StrCat("png '", path, "': ", message));
  }
  std::string bytes(size, '\0');
  if (png_image_write_to_memory(&png, bytes.data(), &size, 0, image.rgb.data(), image.width * 3,
                                nullptr) == 0) {
    const std::string message = png.message;
    png_image_free(&png);
    return absl::InternalError(absl::StrCat("png '", path, "': ", message));
  }
  bytes.resize(size);
  return WriteFileBytes(path, bytes);
}

absl::StatusOr<Image> ReadPng(const std::string& path) {
  png_image png;
  std::memset(&png, 0, sizeof(png));
  png.version = PNG_IMAGE_VERSION;
  if (png_image_begin_read_from_file(&png, path.c_str()) == 0) {
    const std::string message = png.message;
    png_image_free(&png);
    if (message.find("No such file") != std::string::npos) {
      return absl::NotFoundError(absl::StrCat("png '", path, "': ", message));
    }
    return absl::InvalidArgumentError(absl::StrCat("png '", path, "': ", message));
  }
  png.format = PNG_FORMAT_RGB;
  Image image;
  image.width = static_cast<int>(png.width);
  image.height = static_cast<int>(png.height);
  image.rgb.resize(PNG_IMAGE_SIZE(png));
  if (png_image_finish_read(&png, nullptr, image.rgb.data(), 0, nullptr) == 0) {
    const std::string message = png.message;
    png_image_free(&png);
    return absl::InvalidArgumentError(absl::StrCat("png '", path, "': ", message));
  }
  return image;
}

int TextWidth(std::string_view text, int scale) {
  return text.empty() ? 0 : static_cast<int>(text.size()) * kGlyphAdvance * scale - scale;
}

int DrawText(Image* image, int x, int y, std::string_view text, Rgba color, int scale) {
  int pen = x;
  for (char c : text) {
    if (const Glyph* g = FindGlyph(c); g != nullptr) {
      for (int row = 0; row < kGlyphHeight; ++row) {
        for (int col = 0; col < 5; ++col) {
          if ((g->rows[row] >> (4 - col) & 1) == 0) continue;
          for (int sy = 0; sy < scale; ++sy) {
            for (int sx = 0; sx < scale; ++sx) {
              const int px = pen + col * scale + sx;
              const int py = y + row * scale + sy;
              if (px >= 0 && py >= 0 && px < image->width && py < image->height) {
                image->Set(px, py, color);
              }
            }
          }
        }
      }
    }
    pen += kGlyphAdvance * scale;
  }
  return pen - x;
}

Image ComposeSideBySide(const std::vector<Image>& panels, const std::vector<std::string>& captions,
                        Rgba background, int gap) {
  const bool has_captions = std::any_of(captions.begin(), captions.end(),
                                        [](const std::string& s) { return !s.empty(); });
  constexpr int kScale = 2;
  const int bar = has_captions ? kGlyphHeight * kScale + 12 : 0;
  int width = gap;
  int height = 0;
  for (const Image& p : panels) {
    width += p.width + gap;
    height = std::max(height, p.height);
  }
  Image out(std::max(1, width), std::max(1, height + bar + 2 * gap), background);
  const int luminance = (background.r * 3 + background.g * 6 + background.b) / 10;
  const Rgba ink = luminance > 128 ? Rgba{20, 20, 20, 255} : Rgba{235, 235, 235, 255};
  int x0 = gap;
  for (std::size_t i = 0; i < panels.size(); ++i) {
    const Image& p = panels[i];
    if (i < captions.size() && !captions[i].empty()) {
      const int tx = x0 + std::max(0, (p.width - TextWidth(captions[i], kScale)) / 2);
      DrawText(&out, tx, gap + 6, captions[i], ink, kScale);
    }
    for (int y = 0; y < p.height; ++y) {
      std::memcpy(&out.rgb[(static_cast<std::size_t>(y + gap + bar) * out.width + x0) * 3],
                  &p.rgb[static_cast<std::size_t>(y) * p.width * 3],
                  static_cast<std::size_t>(p.width) * 3);
    }
    x0 += p.width + gap;
  }
  return out;
}

}  // namespace scanclean::render
