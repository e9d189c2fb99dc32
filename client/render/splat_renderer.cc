#include "client/render/splat_renderer.h"

#include <algorithm>
#include <array>
#include <cctype>
#include <chrono>
#include <cmath>
#include <limits>
#include <numbers>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "server/core/status_util.h"

namespace scanclean::render {
namespace {

constexpr double kDegree = std::numbers::pi / 180.0;

// World (up = y) to the renderer's z-up frame.
Eigen::Vector3d ToZUp(const Eigen::Vector3d& v, UpAxis up) {
  return up == UpAxis::kZ ? v : Eigen::Vector3d(v.x(), -v.z(), v.y());
}

Rgba Scale(Rgba c, double f) {
  auto ch = [f](std::uint8_t v) {
    return static_cast<std::uint8_t>(std::clamp(std::lround(v * f), 0L, 255L));
  };
  return Rgba{ch(c.r), ch(c.g), ch(c.b), 255};
}

struct Camera {
  Eigen::Vector3d center;             // z-up frame, world units
  Eigen::Vector3d right, up, toward;  // toward: from the target to the camera
  bool perspective = false;
  double scale = 1.0;     // ortho: pixels per world unit
  double distance = 0.0;  // perspective: camera distance from the centre
  double focal = 1.0;     // perspective: pixels at unit depth
  double cx = 0.0, cy = 0.0;
};

Camera MakeCamera(const Eigen::AlignedBox3d& box_zup, const RenderOptions& o) {
  Camera cam;
  const double az = o.view.azimuth_deg * kDegree;
  const double el = o.view.elevation_deg * kDegree;
  cam.toward =
      Eigen::Vector3d(std::sin(az) * std::cos(el), -std::cos(az) * std::cos(el), std::sin(el));
  cam.right = Eigen::Vector3d(std::cos(az), std::sin(az), 0.0);
  cam.up = cam.toward.cross(cam.right).normalized();
  cam.center = box_zup.isEmpty() ? Eigen::Vector3d(Eigen::Vector3d::Zero())
                                 : Eigen::Vector3d(box_zup.center());
  cam.cx = 0.5 * o.width;
  cam.cy = 0.5 * o.height;
  const double usable_w = std::max(1.0, o.width * (1.0 - 2.0 * o.margin));
  const double usable_h = std::max(1.0, o.height * (1.0 - 2.0 * o.margin));
  double reach_r = 0.0;
  double reach_u = 0.0;
  double radius = 0.0;
  if (!box_zup.isEmpty()) {
    for (int corner = 0; corner < 8; ++corner) {
      const Eigen::Vector3d q =
          box_zup.corner(static_cast<Eigen::AlignedBox3d::CornerType>(corner)) - cam.center;
      reach_r = std::max(reach_r, std::abs(q.dot(cam.right)));
      reach_u = std::max(reach_u, std::abs(q.dot(cam.up)));
      radius = std::max(radius, q.norm());
    }
  }
  reach_r = std::max(reach_r, 1e-9);
  reach_u = std::max(reach_u, 1e-9);
  radius = std::max(radius, 1e-9);
  cam.scale = std::min(usable_w / (2.0 * reach_r), usable_h / (2.0 * reach_u));
  if (o.view.perspective) {
    cam.perspective = true;
    const double half_fov = 0.5 * std::clamp(o.view.fov_deg, 5.0, 150.0) * kDegree;
    cam.focal = cam.cy / std::tan(half_fov);
    // Far enough for the bounding sphere to fit the shorter image side.
    const double fit = std::min(usable_w, usable_h) / (2.0 * cam.focal);
    cam.distance = radius * std::sqrt(1.0 + 1.0 / (fit * fit));
  }
  return cam;
}

}  // namespace

absl::StatusOr<View> ParseView(std::string_view spec_in) {
  const std::string spec(spec_in);
  View v;
  if (spec == "front") {
    v.azimuth_deg = 0;
  } else if (spec == "back") {
    v.azimuth_deg = 180;
  } else if (spec == "right") {
    v.azimuth_deg = 90;
  } else if (spec == "left") {
    v.azimuth_deg = -90;
  } else if (spec == "top") {
    v.elevation_deg = 90;
  } else if (spec == "bottom") {
    v.elevation_deg = -90;
  } else if (spec == "iso") {
    v.azimuth_deg = 35;
    v.elevation_deg = 30;
  } else {
    const std::vector<std::string> parts = absl::StrSplit(spec, ',');
    double az = 0, el = 0;
    if (parts.size() != 2 || !absl::SimpleAtod(parts[0], &az) || !absl::SimpleAtod(parts[1], &el) ||
        !std::isfinite(az) || !(el >= -90.0 && el <= 90.0)) {
      return absl::InvalidArgumentError(absl::StrCat(
          "view '", spec,
          "': expected front, back, left, right, top, bottom, iso or AZ,EL in degrees with EL in "
          "[-90, 90]"));
    }
    v.azimuth_deg = az;
    v.elevation_deg = el;
  }
  return v;
}

absl::StatusOr<std::pair<int, int>> ParseSize(std::string_view spec_in) {
  const std::string spec(spec_in);
  const std::vector<std::string> parts = absl::StrSplit(spec, absl::ByAnyChar("xX"));
  int w = 0, h = 0;
  if (parts.size() != 2 || !absl::SimpleAtoi(parts[0], &w) || !absl::SimpleAtoi(parts[1], &h) ||
      w < 1 || h < 1 || w > 16384 || h > 16384) {
    return absl::InvalidArgumentError(
        absl::StrCat("size '", spec, "': expected WxH with 1 <= W, H <= 16384"));
  }
  return std::make_pair(w, h);
}

absl::StatusOr<UpAxis> ParseUpAxis(std::string_view spec) {
  if (spec == "z") return UpAxis::kZ;
  if (spec == "y") return UpAxis::kY;
  return absl::InvalidArgumentError(
      absl::StrCat("up axis '", AbslView(spec), "': expected z or y"));
}

namespace {

// The colourings ParseColorBy knows by name, for error messages.
constexpr char kColorings[] = "auto, rgb, normal, height, label, selection";

// A name that may stand for attribute:NAME on its own: non-empty, no ':' or spaces.
bool IsBareAttributeName(const std::string& name) {
  return !name.empty() && std::all_of(name.begin(), name.end(), [](char ch) {
    return std::isalnum(static_cast<unsigned char>(ch)) || ch == '_' || ch == '-' || ch == '.';
  });
}

}  // namespace

absl::StatusOr<ColorBy> ParseColorBy(std::string_view spec_in) {
  const std::string spec(spec_in);
  ColorBy c;
  if (spec == "auto") {
    c.kind = ColorBy::Kind::kAuto;
  } else if (spec == "rgb") {
    c.kind = ColorBy::Kind::kRgb;
  } else if (spec == "normal") {
    c.kind = ColorBy::Kind::kNormal;
  } else if (spec == "height") {
    c.kind = ColorBy::Kind::kHeight;
  } else if (spec == "label") {
    c.kind = ColorBy::Kind::kLabel;
    c.attribute = "label";
  } else if (spec == "selection") {
    c.kind = ColorBy::Kind::kSelection;
  } else if (spec.rfind("attribute:", 0) == 0 && spec.size() > 10) {
    c.kind = ColorBy::Kind::kAttribute;
    c.attribute = spec.substr(10);
  } else if (spec.rfind("label:", 0) == 0 && spec.size() > 6) {
    c.kind = ColorBy::Kind::kLabel;
    c.attribute = spec.substr(6);
  } else if (IsBareAttributeName(spec)) {
    c.kind = ColorBy::Kind::kAttribute;
    c.attribute = spec;
    c.bare_name = true;
  } else {
    return absl::InvalidArgumentError(absl::StrCat(
        "color-by '", spec, "': expected ", kColorings,
        ", attribute:NAME, label:NAME or the NAME of an attribute (letters, digits, _ - .)"));
  }
  return c;
}

absl::StatusOr<Shading> ParseShading(std::string_view spec) {
  if (spec == "auto") return Shading::kAuto;
  if (spec == "lambert") return Shading::kLambert;
  if (spec == "depth") return Shading::kDepth;
  if (spec == "flat") return Shading::kFlat;
  return absl::InvalidArgumentError(
      absl::StrCat("shading '", AbslView(spec), "': expected auto, lambert, depth or flat"));
}

Rgba ScalarRamp(double t) {
  // Dark blue, violet, magenta-red, orange, pale yellow: monotone in lightness.
  static constexpr std::array<std::array<double, 3>, 5> kStops = {
      {{20, 30, 110}, {110, 40, 150}, {200, 60, 100}, {245, 140, 40}, {250, 235, 130}}};
  if (!std::isfinite(t)) t = 0.0;
  t = std::clamp(t, 0.0, 1.0) * (kStops.size() - 1);
  const std::size_t i = std::min<std::size_t>(kStops.size() - 2, static_cast<std::size_t>(t));
  const double f = t - i;
  auto mix = [&](int ch) {
    return static_cast<std::uint8_t>(
        std::lround(kStops[i][ch] + f * (kStops[i + 1][ch] - kStops[i][ch])));
  };
  return Rgba{mix(0), mix(1), mix(2), 255};
}

Rgba CategoryColor(long long value) {
  static constexpr std::array<Rgba, 8> kTable = {{{150, 160, 175, 255},
                                                  {240, 140, 20, 255},
                                                  {200, 40, 160, 255},
                                                  {40, 150, 60, 255},
                                                  {30, 110, 220, 255},
                                                  {230, 200, 30, 255},
                                                  {120, 70, 40, 255},
                                                  {20, 190, 200, 255}}};
  const long long n = static_cast<long long>(kTable.size());
  return kTable[static_cast<std::size_t>(((value % n) + n) % n)];
}

Eigen::AlignedBox3d WorldBounds(const PointSet& set) {
  Eigen::AlignedBox3d box;
  const Eigen::AlignedBox3f local = set.LocalBounds();
  if (local.isEmpty()) return box;
  box.extend(set.ToWorld(local.min()));
  box.extend(set.ToWorld(local.max()));
  return box;
}

absl::StatusOr<PointColors> ColorPoints(const PointSet& set, std::span<const Slot> slots,
                                        const ColorBy& color_by, UpAxis up,
                                        std::optional<std::pair<double, double>> scalar_range,
                                        std::span<const IdMark> marks) {
  ColorBy::Kind kind = color_by.kind;
  if (kind == ColorBy::Kind::kAuto)
    kind = set.has_colors() ? ColorBy::Kind::kRgb : ColorBy::Kind::kHeight;
  if (kind == ColorBy::Kind::kRgb && !set.has_colors()) {
    return absl::InvalidArgumentError("render: color-by rgb, but the points have no colours");
  }
  if (kind == ColorBy::Kind::kNormal && !set.has_normals()) {
    return absl::InvalidArgumentError("render: color-by normal, but the points have no normals");
  }
  int attribute = -1;
  if (kind == ColorBy::Kind::kAttribute || kind == ColorBy::Kind::kLabel) {
    attribute = set.FindAttribute(color_by.attribute);
    if (attribute < 0) {
      std::vector<std::string> names;
      for (const AttributeSpec& a : set.attributes()) names.push_back(a.name);
      if (color_by.bare_name) {
        return absl::InvalidArgumentError(
            absl::StrCat("render: color-by '", color_by.attribute, "' is neither a colouring (",
                         kColorings, ") nor an attribute of the points (they have: ",
                         names.empty() ? std::string("none") : absl::StrJoin(names, ", "), ")"));
      }
      return absl::InvalidArgumentError(
          absl::StrCat("render: no attribute '", color_by.attribute, "' (the points have: ",
                       names.empty() ? std::string("none") : absl::StrJoin(names, ", "), ")"));
    }
  }
  const auto positions = set.positions();
  double lo = 0.0, hi = 1.0;
  std::string note;
  auto scalar_of = [&](Slot s) -> double {
    if (kind == ColorBy::Kind::kHeight) {
      return ToZUp(set.ToWorld(positions[s]), up).z();
    }
    return set.attribute(attribute)[s];
  };
  if (kind == ColorBy::Kind::kHeight || kind == ColorBy::Kind::kAttribute ||
      kind == ColorBy::Kind::kLabel) {
    if (scalar_range.has_value()) {
      lo = scalar_range->first;
      hi = scalar_range->second;
    } else {
      lo = std::numeric_limits<double>::infinity();
      hi = -lo;
      for (Slot s : slots) {
        const double v = scalar_of(s);
        if (!std::isfinite(v)) continue;
        lo = std::min(lo, v);
        hi = std::max(hi, v);
      }
      if (lo > hi) lo = hi = 0.0;
    }
    const std::string what =
        kind == ColorBy::Kind::kHeight
            ? std::string(up == UpAxis::kZ ? "height z" : "height y")
            : absl::StrCat(kind == ColorBy::Kind::kLabel ? "label " : "attribute ",
                           color_by.attribute);
    note = absl::StrFormat("%s in [%.6g, %.6g]", what, lo, hi);
  } else if (kind == ColorBy::Kind::kRgb) {
    note = "rgb";
  } else if (kind == ColorBy::Kind::kNormal) {
    note = "normal";
  } else {
    note = "selection";
  }
  const double inv_span = hi > lo ? 1.0 / (hi - lo) : 0.0;

  // mark_of[id]: 1 + the index of the first mark that holds id, 0 for none.
  std::vector<std::uint8_t> mark_of;
  const std::size_t mark_count = std::min<std::size_t>(marks.size(), 255);
  for (std::size_t m = mark_count; m-- > 0;) {
    if (marks[m].ids.empty()) continue;
    if (mark_of.empty()) mark_of.assign(set.next_id(), 0);
    for (PointId id : marks[m].ids) {
      if (id < mark_of.size()) mark_of[id] = static_cast<std::uint8_t>(m + 1);
    }
  }
  const Rgba neutral{185, 185, 190, 255};
  auto base_color = [&](Slot s) -> Rgba {
    if (!mark_of.empty() && mark_of[set.id(s)] != 0) return marks[mark_of[set.id(s)] - 1].color;
    switch (kind) {
      case ColorBy::Kind::kRgb:
        return set.colors()[s];
      case ColorBy::Kind::kNormal: {
        const Eigen::Vector3f n = set.normals()[s];
        auto ch = [](float v) {
          return static_cast<std::uint8_t>(
              std::clamp(std::lround((v * 0.5f + 0.5f) * 255.0f), 0L, 255L));
        };
        return Rgba{ch(n.x()), ch(n.y()), ch(n.z()), 255};
      }
      case ColorBy::Kind::kHeight:
      case ColorBy::Kind::kAttribute:
        return ScalarRamp((scalar_of(s) - lo) * inv_span);
      case ColorBy::Kind::kLabel:
        return CategoryColor(std::llround(set.attribute(attribute)[s]));
      default:
        return neutral;
    }
  };
  PointColors result;
  result.colors.reserve(slots.size());
  for (Slot s : slots) result.colors.push_back(base_color(s));
  result.note = std::move(note);
  result.scalar_min = lo;
  result.scalar_max = hi;
  return result;
}

absl::StatusOr<Image> RenderPoints(const PointSet& set, const RenderOptions& o,
                                   std::span<const PointId> selected, RenderStats* stats) {
  const auto start = std::chrono::steady_clock::now();
  if (o.width < 1 || o.height < 1 || o.width > 16384 || o.height > 16384) {
    return absl::InvalidArgumentError("render: width and height must be in [1, 16384]");
  }
  if (!(o.splat_scale > 0.0) || !(o.point_size_px >= 0.0) || !(o.margin >= 0.0 && o.margin < 0.5)) {
    return absl::InvalidArgumentError(
        "render: splat_scale must be > 0, point_size_px >= 0, margin in [0, 0.5)");
  }

  Shading shading = o.shading;
  if (shading == Shading::kAuto) shading = set.has_normals() ? Shading::kLambert : Shading::kDepth;
  if (shading == Shading::kLambert && !set.has_normals()) shading = Shading::kDepth;

  // --- Camera ---------------------------------------------------------------------------
  const Eigen::AlignedBox3d world_box = o.fit_bounds.has_value() ? *o.fit_bounds : WorldBounds(set);
  Eigen::AlignedBox3d box_zup;
  if (!world_box.isEmpty()) {
    for (int corner = 0; corner < 8; ++corner) {
      box_zup.extend(
          ToZUp(world_box.corner(static_cast<Eigen::AlignedBox3d::CornerType>(corner)), o.up));
    }
  }
  const Camera cam = MakeCamera(box_zup, o);
  const Eigen::Vector3d offset = ToZUp(set.origin(), o.up) - cam.center;

  // --- Project --------------------------------------------------------------------------
  struct Projected {
    float x, y;   // pixel coordinates (continuous; pixel centres at +0.5)
    float depth;  // larger is nearer
    float pixels_per_unit;
    Slot slot;
  };
  std::vector<Projected> projected;
  projected.reserve(set.size());
  const auto positions = set.positions();
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (!set.is_live(s)) continue;
    const Eigen::Vector3d q = ToZUp(positions[s].cast<double>(), o.up) + offset;
    const double a = q.dot(cam.right);
    const double b = q.dot(cam.up);
    const double c = q.dot(cam.toward);
    Projected p;
    p.slot = s;
    if (cam.perspective) {
      const double z = cam.distance - c;
      if (z <= 1e-6 * cam.distance) continue;
      const double f = cam.focal / z;
      p.x = static_cast<float>(cam.cx + a * f);
      p.y = static_cast<float>(cam.cy - b * f);
      p.depth = static_cast<float>(-z);
      p.pixels_per_unit = static_cast<float>(f);
    } else {
      p.x = static_cast<float>(cam.cx + a * cam.scale);
      p.y = static_cast<float>(cam.cy - b * cam.scale);
      p.depth = static_cast<float>(c);
      p.pixels_per_unit = static_cast<float>(cam.scale);
    }
    if (!std::isfinite(p.x) || !std::isfinite(p.y)) continue;
    projected.push_back(p);
  }

  // --- Splat radius from the projected spacing --------------------------------------------
  const double max_radius = std::max(1.0, std::min(o.width, o.height) / 20.0);
  double estimated_radius = 0.75;
  // Per point: the radius its own screen cell's occupancy suggests (sparser regions get
  // larger discs), within [0.5, 2.5] times the global estimate.
  std::vector<float> local_radius;
  {
    std::size_t on_screen = 0;
    for (const Projected& p : projected) {
      on_screen += (p.x >= 0 && p.y >= 0 && p.x < o.width && p.y < o.height) ? 1 : 0;
    }
    if (on_screen > 0) {
      // Grow the cell until cells hold a few points each; points per occupied cell then
      // approximate the surface density on screen (two layers: front and back).
      for (int g = 1;; g *= 2) {
        const int gw = (o.width + g - 1) / g;
        const int gh = (o.height + g - 1) / g;
        std::vector<std::uint32_t> counts(static_cast<std::size_t>(gw) * gh, 0);
        for (const Projected& p : projected) {
          if (!(p.x >= 0 && p.y >= 0 && p.x < o.width && p.y < o.height)) continue;
          ++counts[static_cast<std::size_t>(p.y / g) * gw + static_cast<std::size_t>(p.x / g)];
        }
        // The cell occupancy the median point sees, so that neither a few isolated points
        // (outliers) nor a few crowded spots (silhouettes, grazing views) set the radius.
        std::vector<std::uint32_t> occupied;
        for (std::uint32_t c : counts) {
          if (c > 0) occupied.push_back(c);
        }
        std::sort(occupied.begin(), occupied.end());
        double per_cell = 0.0;
        std::size_t seen = 0;
        for (std::uint32_t c : occupied) {
          seen += c;
          if (2 * seen >= on_screen) {
            per_cell = c;
            break;
          }
        }
        if (per_cell >= 4.0 || g >= 64) {
          // Discs of one spacing close the gaps of irregular (random) sampling as well.
          estimated_radius = g * std::sqrt(2.0 / per_cell);
          local_radius.resize(projected.size());
          for (std::size_t i = 0; i < projected.size(); ++i) {
            const Projected& p = projected[i];
            double r = estimated_radius;
            if (p.x >= 0 && p.y >= 0 && p.x < o.width && p.y < o.height) {
              const std::uint32_t c = counts[static_cast<std::size_t>(p.y / g) * gw +
                                             static_cast<std::size_t>(p.x / g)];
              r = std::clamp(g * std::sqrt(2.0 / c), 0.5 * estimated_radius,
                             2.5 * estimated_radius);
            }
            local_radius[i] = static_cast<float>(r);
          }
          break;
        }
      }
    }
  }
  const bool use_radii = set.has_radii() && o.point_size_px <= 0.0;
  const auto radii = set.radii();
  // Isolated points get large radii from their far neighbours; cap them at a few times the
  // typical radius so that a stray point does not cover the surface behind it.
  double radius_cap = max_radius;
  if (use_radii && !projected.empty()) {
    std::vector<float> sample;
    const std::size_t step = std::max<std::size_t>(1, projected.size() / 4096);
    for (std::size_t i = 0; i < projected.size(); i += step) {
      const float r = radii[projected[i].slot];
      if (r > 0.0f) sample.push_back(r * projected[i].pixels_per_unit);
    }
    if (!sample.empty()) {
      std::nth_element(sample.begin(), sample.begin() + sample.size() / 2, sample.end());
      radius_cap = std::max(estimated_radius, 2.5 * sample[sample.size() / 2]);
    }
  }

  // --- Colours --------------------------------------------------------------------------
  std::vector<Slot> slots(projected.size());
  for (std::size_t i = 0; i < projected.size(); ++i) slots[i] = projected[i].slot;
  const IdMark selection{selected, o.selection_color};
  absl::StatusOr<PointColors> colors = ColorPoints(set, slots, o.color_by, o.up, o.scalar_range,
                                                   std::span<const IdMark>(&selection, 1));
  if (!colors.ok()) return colors.status();

  float dmin = std::numeric_limits<float>::infinity();
  float dmax = -dmin;
  for (const Projected& p : projected) {
    dmin = std::min(dmin, p.depth);
    dmax = std::max(dmax, p.depth);
  }
  const double inv_depth = dmax > dmin ? 1.0 / (dmax - dmin) : 0.0;
  const Eigen::Vector3d light = (cam.toward + 0.35 * cam.up - 0.25 * cam.right).normalized();
  auto shade = [&](const Projected& p) -> double {
    switch (shading) {
      case Shading::kLambert: {
        const Eigen::Vector3d n = ToZUp(set.normals()[p.slot].cast<double>(), o.up);
        const double len = n.norm();
        if (!(len > 0.0)) return 0.75;
        return 0.28 + 0.72 * std::abs(n.dot(light)) / len;
      }
      case Shading::kDepth:
        return 0.5 + 0.5 * (p.depth - dmin) * inv_depth;
      default:
        return 1.0;
    }
  };

  // --- Rasterise ------------------------------------------------------------------------
  Image image(o.width, o.height, o.background);
  std::vector<float> zbuffer(static_cast<std::size_t>(o.width) * o.height,
                             -std::numeric_limits<float>::infinity());
  std::size_t drawn = 0;
  double radius_sum = 0.0;
  for (std::size_t i = 0; i < projected.size(); ++i) {
    const Projected& p = projected[i];
    double r = local_radius.empty() ? estimated_radius : local_radius[i];
    if (o.point_size_px > 0.0) {
      r = o.point_size_px;
    } else if (use_radii && radii[p.slot] > 0.0f) {
      r = std::min<double>(radii[p.slot] * p.pixels_per_unit, radius_cap);
    }
    r = std::clamp(r * (o.point_size_px > 0.0 ? 1.0 : o.splat_scale), 0.5, max_radius);
    const int x0 = std::max(0, static_cast<int>(std::floor(p.x - r)));
    const int x1 = std::min(o.width - 1, static_cast<int>(std::floor(p.x + r)));
    const int y0 = std::max(0, static_cast<int>(std::floor(p.y - r)));
    const int y1 = std::min(o.height - 1, static_cast<int>(std::floor(p.y + r)));
    if (x0 > x1 || y0 > y1) continue;
    const float r2 = static_cast<float>(r * r);
    const int px = static_cast<int>(std::floor(p.x));
    const int py = static_cast<int>(std::floor(p.y));
    bool any = false;
    Rgba color{};
    bool colored = false;
    for (int y = y0; y <= y1; ++y) {
      const float dy = y + 0.5f - p.y;
      for (int x = x0; x <= x1; ++x) {
        const float dx = x + 0.5f - p.x;
        // The pixel under the centre always belongs to the splat, however small.
        if (dx * dx + dy * dy > r2 && !(x == px && y == py)) continue;
        float& z = zbuffer[static_cast<std::size_t>(y) * o.width + x];
        if (p.depth <= z) continue;
        z = p.depth;
        if (!colored) {
          color = Scale(colors->colors[i], shade(p));
          colored = true;
        }
        image.Set(x, y, color);
        any = true;
      }
    }
    if (any) {
      ++drawn;
      radius_sum += r;
    }
  }

  if (stats != nullptr) {
    stats->points = projected.size();
    stats->splats_drawn = drawn;
    stats->covered_pixels =
        static_cast<std::size_t>(std::count_if(zbuffer.begin(), zbuffer.end(), [](float z) {
          return z != -std::numeric_limits<float>::infinity();
        }));
    stats->splat_radius_px = drawn > 0 ? radius_sum / drawn : 0.0;
    stats->color_note = colors->note;
    stats->scalar_min = colors->scalar_min;
    stats->scalar_max = colors->scalar_max;
    stats->milliseconds =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  }
  return image;
}

}  // namespace scanclean::render
