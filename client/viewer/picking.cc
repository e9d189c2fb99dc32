#include "client/viewer/picking.h"

#include <cmath>
#include <limits>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"

namespace scanclean::viewer {

std::optional<Slot> PickPoint(const PointSet& set, const Camera& camera, double x, double y,
                              const DepthWindow& window, double radius_px) {
  if (window.depth.size() != static_cast<std::size_t>(window.width) * window.height) {
    return std::nullopt;
  }
  // The drawn pixel nearest to the pointer.
  double best = std::numeric_limits<double>::infinity();
  double px = 0.0, py = 0.0, depth = 1.0;
  for (int row = 0; row < window.height; ++row) {
    for (int col = 0; col < window.width; ++col) {
      const float d = window.depth[static_cast<std::size_t>(row) * window.width + col];
      if (!(d < 1.0f)) continue;
      const double cx = window.x0 + col + 0.5, cy = window.y0 + row + 0.5;
      const double dist = std::hypot(cx - x, cy - y);
      if (dist < best) {
        best = dist;
        px = cx;
        py = cy;
        depth = d;
      }
    }
  }
  if (!std::isfinite(best)) return std::nullopt;
  // A 24-bit depth buffer holds the depth to 2^-24; allow a few steps.
  constexpr double kDepthTolerance = 16.0 / (1 << 24);
  std::optional<Slot> at_depth, front;
  double at_depth_dist = std::numeric_limits<double>::infinity();
  double front_depth = std::numeric_limits<double>::infinity();
  const auto positions = set.positions();
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (!set.is_live(s)) continue;
    const Eigen::Vector3d world = set.ToWorld(positions[s]);
    const Eigen::Vector2d screen = camera.Project(world);
    const double dist = std::hypot(screen.x() - px, screen.y() - py);
    if (!(dist <= radius_px)) continue;
    const double d = camera.DepthOf(world);
    if (std::abs(d - depth) <= kDepthTolerance && dist < at_depth_dist) {
      at_depth_dist = dist;
      at_depth = s;
    }
    if (d < front_depth) {
      front_depth = d;
      front = s;
    }
  }
  return at_depth.has_value() ? at_depth : front;
}

std::string DescribePoint(const PointSet& set, Slot slot) {
  const Eigen::Vector3d p = set.ToWorld(set.positions()[slot]);
  std::vector<std::string> fields = {
      absl::StrCat("\"id\":", set.id(slot)),
      absl::StrFormat("\"position\":[%.9g,%.9g,%.9g]", p.x(), p.y(), p.z())};
  if (set.has_normals()) {
    const Eigen::Vector3f& n = set.normals()[slot];
    fields.push_back(absl::StrFormat("\"normal\":[%.6g,%.6g,%.6g]", n.x(), n.y(), n.z()));
  }
  if (set.has_colors()) {
    const Rgba c = set.colors()[slot];
    fields.push_back(absl::StrFormat("\"color\":[%d,%d,%d,%d]", c.r, c.g, c.b, c.a));
  }
  if (set.has_radii()) fields.push_back(absl::StrFormat("\"radius\":%.6g", set.radii()[slot]));
  std::vector<std::string> attributes;
  for (std::size_t i = 0; i < set.attributes().size(); ++i) {
    const double v = set.attribute(static_cast<int>(i))[slot];
    attributes.push_back(std::isfinite(v)
                             ? absl::StrFormat("\"%s\":%.9g", set.attributes()[i].name, v)
                             : absl::StrFormat("\"%s\":null", set.attributes()[i].name));
  }
  fields.push_back(absl::StrCat("\"attributes\":{", absl::StrJoin(attributes, ","), "}"));
  return absl::StrCat("{", absl::StrJoin(fields, ","), "}");
}

}  // namespace scanclean::viewer
