// A software splat renderer: points as screen-aligned discs in a z-buffer, no display needed.
//
// The camera looks at the bounds of the input (or given `fit_bounds`) from a direction set
// by azimuth and elevation, orthographic by default. Each point becomes a disc whose radius
// comes from the splat radius column when present, otherwise from the projected sample
// spacing (estimated from how many points fall into each screen cell); radii from the column
// are capped at 2.5 times their median so that isolated points stay small. The nearest disc wins
// each pixel. Shading is Lambertian with a headlight when the points have normals (two-sided:
// normals need not be oriented), otherwise by depth. Single-threaded and deterministic.
#ifndef SCANCLEAN_CLIENT_RENDER_SPLAT_RENDERER_H_
#define SCANCLEAN_CLIENT_RENDER_SPLAT_RENDERER_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "client/render/image.h"
#include "server/core/point_set.h"

namespace scanclean::render {

struct View {
  double azimuth_deg = 0.0;    // around the up axis; 0 looks from the front (-y side, z up)
  double elevation_deg = 0.0;  // above the horizon; 90 looks down
  bool perspective = false;
  double fov_deg = 40.0;  // vertical field of view for perspective
};

// "front", "back", "left", "right", "top", "bottom", "iso", or "AZ,EL" in degrees.
absl::StatusOr<View> ParseView(std::string_view spec);
// "WxH" with 1 <= W, H <= 16384.
absl::StatusOr<std::pair<int, int>> ParseSize(std::string_view spec);

enum class UpAxis { kZ, kY };
// "z" or "y".
absl::StatusOr<UpAxis> ParseUpAxis(std::string_view spec);

struct ColorBy {
  enum class Kind { kAuto, kRgb, kNormal, kHeight, kAttribute, kLabel, kSelection };
  Kind kind = Kind::kAuto;
  std::string attribute;  // kAttribute: the scalar's name; kLabel: "label"
  // kAttribute given as a bare NAME rather than attribute:NAME: when the points have no such
  // attribute, the error lists the built-in colourings as well as the attributes.
  bool bare_name = false;
};
// "auto", "rgb", "normal", "height", "attribute:NAME", "label", "label:NAME", "selection", or
// a bare NAME (letters, digits, '_', '-', '.') that is none of these: the same as
// attribute:NAME, e.g. "outlier_score".
absl::StatusOr<ColorBy> ParseColorBy(std::string_view spec);

enum class Shading { kAuto, kLambert, kDepth, kFlat };
// "auto", "lambert", "depth", "flat".
absl::StatusOr<Shading> ParseShading(std::string_view spec);

struct RenderOptions {
  int width = 1024;
  int height = 768;
  View view;
  UpAxis up = UpAxis::kZ;
  ColorBy color_by;
  Shading shading = Shading::kAuto;
  Rgba background{250, 250, 250, 255};
  Rgba selection_color{230, 30, 40, 255};
  double splat_scale = 1.0;    // multiplies every splat radius
  double point_size_px = 0.0;  // > 0: fixed splat radius in pixels, overrides the rest
  double margin = 0.04;        // share of the image left free around the fitted bounds
  // World-space box the camera frames; unset: the bounds of the live points. Rendering two
  // sets with the same box and view gives pictures that overlay exactly.
  std::optional<Eigen::AlignedBox3d> fit_bounds;
  // Range of the scalar mapped through the ramp (height, attribute); unset: the data's range.
  std::optional<std::pair<double, double>> scalar_range;
};

struct RenderStats {
  std::size_t points = 0;          // live points projected
  std::size_t splats_drawn = 0;    // splats that won at least one pixel of the z-buffer
  std::size_t covered_pixels = 0;  // pixels not showing the background
  double splat_radius_px = 0.0;    // mean splat radius used
  std::string color_note;          // e.g. "height z in [0, 2.1]", "attribute label in [0, 2]"
  double scalar_min = 0.0;         // range of the scalar mapped through the ramp, if any
  double scalar_max = 0.0;
  double milliseconds = 0.0;
};

// Ids drawn in one colour over a colouring.
struct IdMark {
  std::span<const PointId> ids;
  Rgba color;
};

// The colour of each of `slots` under `color_by` (kAuto: rgb when the points have colours,
// else height), with the ids of each of `marks` in its colour (an earlier mark wins where
// they overlap). Scalars run through ScalarRamp over
// `scalar_range`, or over the range of the finite values at `slots`. InvalidArgument for a
// colouring the points lack (rgb, normal, an unknown attribute). Shared by RenderPoints and
// the viewer, so that both colour a point alike.
struct PointColors {
  std::vector<Rgba> colors;  // one per slot given
  std::string note;          // as RenderStats::color_note
  double scalar_min = 0.0;
  double scalar_max = 0.0;
};
absl::StatusOr<PointColors> ColorPoints(const PointSet& set, std::span<const Slot> slots,
                                        const ColorBy& color_by, UpAxis up,
                                        std::optional<std::pair<double, double>> scalar_range,
                                        std::span<const IdMark> marks);

// Renders the live points of `set`; `selected` (ids, any order) are drawn in
// selection_color. InvalidArgument for an unknown attribute or bad options.
absl::StatusOr<Image> RenderPoints(const PointSet& set, const RenderOptions& options,
                                   std::span<const PointId> selected = {},
                                   RenderStats* stats = nullptr);

// World-space bounds of the live points (empty box when there are none).
Eigen::AlignedBox3d WorldBounds(const PointSet& set);

// The ramp used for scalars: t in [0, 1] (clamped) -> colour, dark blue to yellow.
Rgba ScalarRamp(double t);
// Colours for small integer classes (0, 1, 2, ...), cycling after the table ends.
Rgba CategoryColor(long long value);

}  // namespace scanclean::render

#endif  // SCANCLEAN_CLIENT_RENDER_SPLAT_RENDERER_H_
