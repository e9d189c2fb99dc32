#include "client/viewer/camera.h"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace scanclean::viewer {
namespace {

constexpr double kDegree = std::numbers::pi / 180.0;

Eigen::Matrix3d ToZUpMatrix(render::UpAxis up) {
  Eigen::Matrix3d m = Eigen::Matrix3d::Identity();
  if (up == render::UpAxis::kY) {
    // (x, y, z) -> (x, -z, y), as the renderer's ToZUp.
    m << 1, 0, 0, 0, 0, -1, 0, 1, 0;
  }
  return m;
}

// A point of the unit trackball under normalised image coordinates (x, y in [-1, 1]).
Eigen::Vector3d OnBall(double x, double y) {
  const double d2 = x * x + y * y;
  if (d2 <= 0.5) return Eigen::Vector3d(x, y, std::sqrt(1.0 - d2));
  // Outside the ball: the hyperbolic sheet (smooth at the rim, no flip at the edge).
  return Eigen::Vector3d(x, y, 0.5 / std::sqrt(d2)).normalized();
}

}  // namespace

Camera Camera::Fit(const render::View& view, render::UpAxis up,
                   const Eigen::AlignedBox3d& world_box, int width, int height, double margin) {
  Camera cam;
  cam.to_zup_ = ToZUpMatrix(up);
  cam.width_ = std::max(1, width);
  cam.height_ = std::max(1, height);
  const double az = view.azimuth_deg * kDegree;
  const double el = view.elevation_deg * kDegree;
  const Eigen::Vector3d toward(std::sin(az) * std::cos(el), -std::cos(az) * std::cos(el),
                               std::sin(el));
  const Eigen::Vector3d right(std::cos(az), std::sin(az), 0.0);
  const Eigen::Vector3d up_axis = toward.cross(right).normalized();
  cam.axes_.row(0) = right;
  cam.axes_.row(1) = up_axis;
  cam.axes_.row(2) = toward;
  cam.FitTo(world_box, margin);
  return cam;
}

void Camera::FitTo(const Eigen::AlignedBox3d& world_box, double margin) {
  Eigen::AlignedBox3d box;
  if (!world_box.isEmpty()) {
    for (int c = 0; c < 8; ++c) {
      box.extend(to_zup_ * world_box.corner(static_cast<Eigen::AlignedBox3d::CornerType>(c)));
    }
  }
  target_ =
      box.isEmpty() ? Eigen::Vector3d(Eigen::Vector3d::Zero()) : Eigen::Vector3d(box.center());
  double reach_r = 0.0, reach_u = 0.0, radius = 0.0;
  if (!box.isEmpty()) {
    for (int c = 0; c < 8; ++c) {
      const Eigen::Vector3d q =
          box.corner(static_cast<Eigen::AlignedBox3d::CornerType>(c)) - target_;
      reach_r = std::max(reach_r, std::abs(q.dot(axes_.row(0))));
      reach_u = std::max(reach_u, std::abs(q.dot(axes_.row(1))));
      radius = std::max(radius, q.norm());
    }
  }
  reach_r = std::max(reach_r, 1e-9);
  reach_u = std::max(reach_u, 1e-9);
  const double usable_w = std::max(1.0, width_ * (1.0 - 2.0 * margin));
  const double usable_h = std::max(1.0, height_ * (1.0 - 2.0 * margin));
  scale_ = std::min(usable_w / (2.0 * reach_r), usable_h / (2.0 * reach_u));
  depth_half_ = std::max(4.0 * radius, 1e-6);
}

void Camera::Resize(int width, int height) {
  width_ = std::max(1, width);
  height_ = std::max(1, height);
}

void Camera::Orbit(double x0, double y0, double x1, double y1) {
  const double s = 1.0 / (0.5 * std::min(width_, height_));
  const Eigen::Vector3d a = OnBall((x0 - 0.5 * width_) * s, (0.5 * height_ - y0) * s);
  const Eigen::Vector3d b = OnBall((x1 - 0.5 * width_) * s, (0.5 * height_ - y1) * s);
  // The rotation taking a to b turns the scene in camera coordinates: camera = r * axes * p.
  const Eigen::Matrix3d r = Eigen::Quaterniond::FromTwoVectors(a, b).toRotationMatrix();
  axes_ = (r * axes_).eval();
  // Re-orthonormalise against drift.
  Eigen::Vector3d toward = axes_.row(2).normalized();
  Eigen::Vector3d right = (axes_.row(1).cross(toward)).normalized();
  axes_.row(0) = right;
  axes_.row(1) = toward.cross(right);
  axes_.row(2) = toward;
}

void Camera::Pan(double dx, double dy) {
  target_ -= (axes_.row(0).transpose() * dx - axes_.row(1).transpose() * dy) / scale_;
}

void Camera::ZoomAt(double x, double y, double factor) {
  if (!(factor > 0.0) || !std::isfinite(factor)) return;
  const double ox = x - 0.5 * width_;
  const double oy = y - 0.5 * height_;
  const Eigen::Vector3d under =
      target_ + axes_.row(0).transpose() * (ox / scale_) - axes_.row(1).transpose() * (oy / scale_);
  scale_ *= factor;
  target_ =
      under - axes_.row(0).transpose() * (ox / scale_) + axes_.row(1).transpose() * (oy / scale_);
}

Eigen::Matrix3d Camera::WorldToCamera() const { return axes_ * to_zup_; }

Eigen::Matrix4f Camera::LocalToClip(const Eigen::Vector3d& origin) const {
  // camera = axes * (to_zup * (origin + local) - target)
  const Eigen::Matrix3d rot = WorldToCamera();
  const Eigen::Vector3d offset = axes_ * (to_zup_ * origin - target_);
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  const double sx = scale_ / (0.5 * width_);
  const double sy = scale_ / (0.5 * height_);
  const double sz = -1.0 / depth_half_;  // nearer (larger toward) -> smaller depth
  const Eigen::Vector3d scales(sx, sy, sz);
  m.topLeftCorner<3, 3>() = scales.asDiagonal() * rot;
  m.topRightCorner<3, 1>() = scales.asDiagonal() * offset;
  return m.cast<float>();
}

Eigen::Vector3d Camera::Unproject(double x, double y) const {
  const Eigen::Vector3d zup = target_ + axes_.row(0).transpose() * ((x - 0.5 * width_) / scale_) -
                              axes_.row(1).transpose() * ((y - 0.5 * height_) / scale_);
  return to_zup_.transpose() * zup;
}

Eigen::Vector2d Camera::Project(const Eigen::Vector3d& world) const {
  const Eigen::Vector3d q = to_zup_ * world - target_;
  return {0.5 * width_ + axes_.row(0).dot(q) * scale_,
          0.5 * height_ - axes_.row(1).dot(q) * scale_};
}

double Camera::DepthOf(const Eigen::Vector3d& world) const {
  const double toward = axes_.row(2).dot(to_zup_ * world - target_);
  return 0.5 * (1.0 - toward / depth_half_);
}

Eigen::Vector3d Camera::UnprojectDepth(double x, double y, double depth) const {
  const double toward = (1.0 - 2.0 * depth) * depth_half_;
  return Unproject(x, y) + to_zup_.transpose() * axes_.row(2).transpose() * toward;
}

Eigen::Vector3d Camera::ViewDirection() const {
  return -(to_zup_.transpose() * axes_.row(2).transpose());
}

}  // namespace scanclean::viewer
