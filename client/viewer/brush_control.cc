#include "client/viewer/brush_control.h"

#include <algorithm>
#include <cmath>
#include <iterator>
#include <numbers>

namespace scanclean::viewer {

DepthWindow DepthWindow::Around(double x, double y, double radius_px, int image_width,
                                int image_height) {
  DepthWindow w;
  const double r = std::max(0.0, radius_px);
  const int x0 = std::clamp(static_cast<int>(std::floor(x - r)), 0, std::max(0, image_width));
  const int y0 = std::clamp(static_cast<int>(std::floor(y - r)), 0, std::max(0, image_height));
  const int x1 = std::clamp(static_cast<int>(std::ceil(x + r)), 0, std::max(0, image_width));
  const int y1 = std::clamp(static_cast<int>(std::ceil(y + r)), 0, std::max(0, image_height));
  w.x0 = x0;
  w.y0 = y0;
  w.width = std::max(0, x1 - x0);
  w.height = std::max(0, y1 - y0);
  return w;
}

std::optional<double> RobustDepth(const DepthWindow& window, double x, double y, double radius_px,
                                  int min_pixels) {
  if (window.depth.size() != static_cast<std::size_t>(window.width) * window.height) {
    return std::nullopt;
  }
  std::vector<double> depths;
  const double r2 = radius_px * radius_px;
  for (int row = 0; row < window.height; ++row) {
    const double dy = window.y0 + row + 0.5 - y;
    for (int col = 0; col < window.width; ++col) {
      const double dx = window.x0 + col + 0.5 - x;
      if (dx * dx + dy * dy > r2) continue;
      const float d = window.depth[static_cast<std::size_t>(row) * window.width + col];
      if (d < 1.0f && d >= 0.0f) depths.push_back(d);
    }
  }
  if (depths.empty() || static_cast<int>(depths.size()) < min_pixels) return std::nullopt;
  const auto median_of = [](std::vector<double> v) {
    const std::size_t mid = v.size() / 2;
    std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(mid), v.end());
    return v[mid];
  };
  const double median = median_of(depths);
  std::vector<double> deviations(depths.size());
  for (std::size_t i = 0; i < depths.size(); ++i) deviations[i] = std::abs(depths[i] - median);
  // 1.4826 * MAD estimates the standard deviation of a normal sample.
  const double tolerance = std::max(3.0 * 1.4826 * median_of(deviations), 1e-9);
  double sum = 0.0;
  int count = 0;
  for (double d : depths) {
    if (std::abs(d - median) <= tolerance) {
      sum += d;
      ++count;
    }
  }
  return sum / count;
}

Placement PlaceBrush(const Camera& camera, double x, double y, const DepthWindow& window,
                     double radius_px, bool follow_surface, const Eigen::Vector3d& current) {
  Placement p;
  if (follow_surface) {
    if (std::optional<double> depth = RobustDepth(window, x, y, radius_px); depth.has_value()) {
      p.center = camera.UnprojectDepth(x, y, *depth);
      p.on_surface = true;
      return p;
    }
  }
  p.center = camera.UnprojectDepth(x, y, camera.DepthOf(current));
  return p;
}

Brush AlignToView(Brush brush, const Camera& camera) {
  // Columns right, up, toward in world coordinates: a rotation (right x up = toward).
  const Eigen::Matrix3d frame = camera.WorldToCamera().transpose();
  brush.rotation = Eigen::Quaterniond(frame).normalized();
  return brush;
}

Brush RotateOnScreen(Brush brush, const Camera& camera, double radians, bool about_right) {
  const Eigen::Matrix3d frame = camera.WorldToCamera().transpose();
  const Eigen::Vector3d axis = about_right ? frame.col(0) : frame.col(2);
  brush.rotation =
      (Eigen::Quaterniond(Eigen::AngleAxisd(radians, axis.normalized())) * brush.rotation)
          .normalized();
  return brush;
}

Brush ResizeBrush(Brush brush, const Camera& camera, double factor, bool depth_only,
                  double min_extent, double max_extent) {
  if (!(factor > 0.0) || !std::isfinite(factor)) return brush;
  const auto scale = [&](int i) {
    brush.half_extents[i] = std::clamp(brush.half_extents[i] * factor, min_extent, max_extent);
  };
  if (!depth_only) {
    for (int i = 0; i < 3; ++i) scale(i);
    return brush;
  }
  const Eigen::Matrix3d axes = brush.rotation.normalized().toRotationMatrix();
  const Eigen::Vector3d view = camera.ViewDirection();
  int best = 0;
  for (int i = 1; i < 3; ++i) {
    if (std::abs(axes.col(i).dot(view)) > std::abs(axes.col(best).dot(view))) best = i;
  }
  scale(best);
  return brush;
}

std::vector<Eigen::Vector3d> StrokeSampler::Begin(const Eigen::Vector3d& c) {
  last_ = c;
  return {c};
}

std::vector<Eigen::Vector3d> StrokeSampler::MoveTo(const Eigen::Vector3d& c) {
  if (!last_.has_value()) return Begin(c);
  const Eigen::Vector3d from = *last_;
  const double distance = (c - from).norm();
  std::vector<Eigen::Vector3d> out;
  if (!(distance >= spacing_)) return out;
  const int n = static_cast<int>(std::floor(distance / spacing_));
  for (int k = 1; k <= n; ++k) out.push_back(from + (c - from) * (k * spacing_ / distance));
  last_ = out.back();
  return out;
}

double StrokeSpacing(const Brush& brush) { return 0.5 * brush.half_extents.minCoeff(); }

std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>> BrushOutline(const Brush& brush,
                                                                      int segments) {
  const Eigen::Matrix3d r = brush.rotation.normalized().toRotationMatrix();
  const Eigen::Vector3d& h = brush.half_extents;
  const auto world = [&](const Eigen::Vector3d& local) -> Eigen::Vector3d {
    return brush.center + r * local.cwiseProduct(h);
  };
  std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>> lines;
  if (brush.shape == BrushShape::kBox) {
    // Corner c has coordinate ±1 along axis i by bit i; an edge joins corners one bit apart.
    const auto corner = [&](int c) {
      return world(Eigen::Vector3d(c & 1 ? 1 : -1, c & 2 ? 1 : -1, c & 4 ? 1 : -1));
    };
    for (int c = 0; c < 8; ++c) {
      for (int bit : {1, 2, 4}) {
        if ((c & bit) == 0) lines.emplace_back(corner(c), corner(c | bit));
      }
    }
    return lines;
  }
  segments = std::max(segments, 8);
  for (int plane = 0; plane < 3; ++plane) {
    const int a = plane, b = (plane + 1) % 3;
    const auto at = [&](int k) {
      const double t = 2.0 * std::numbers::pi * k / segments;
      Eigen::Vector3d local = Eigen::Vector3d::Zero();
      local[a] = std::cos(t);
      local[b] = std::sin(t);
      return world(local);
    };
    for (int k = 0; k < segments; ++k) lines.emplace_back(at(k), at(k + 1));
  }
  return lines;
}

std::vector<PointId> IdsInBrush(const PointSet& set, const Brush& brush) {
  const BrushVolume volume(brush, set.origin());
  const auto positions = set.positions();
  std::vector<PointId> ids;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s) && volume.Contains(positions[s])) ids.push_back(set.id(s));
  }
  std::sort(ids.begin(), ids.end());
  return ids;
}

void ChangeSelection(SelectionChange change, const std::vector<PointId>& ids,
                     std::vector<PointId>* selection) {
  std::vector<PointId> out;
  if (change == SelectionChange::kAdd) {
    std::set_union(selection->begin(), selection->end(), ids.begin(), ids.end(),
                   std::back_inserter(out));
  } else {
    std::set_difference(selection->begin(), selection->end(), ids.begin(), ids.end(),
                        std::back_inserter(out));
  }
  *selection = std::move(out);
}

}  // namespace scanclean::viewer
