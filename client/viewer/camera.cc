#include "client/viewer/camera.h"

#include <algorithm>
#include <cmath>
#include <limits>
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
                   const Eigen::AlignedBox3d& world_box, int width, int height,
                   double field_of_view, double margin) {
  Camera cam;
  cam.SetFieldOfView(field_of_view);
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
  if (!perspective() || box.isEmpty()) return;
  // In perspective the eye sits at k / scale from the target (k = height / 2 / tan(fov / 2)),
  // and a corner at camera offset (x, y, z) shows |x| k s / (k - z s) pixels off the centre:
  // that stays within half the usable width for s <= (w/2) k / (|x| k + (w/2) z), likewise
  // for y. The eye also stays out of the box (k / s > z).
  const double k = 0.5 * height_ / std::tan(0.5 * fov_deg_ * kDegree);
  for (int c = 0; c < 8; ++c) {
    const Eigen::Vector3d q =
        axes_ * (box.corner(static_cast<Eigen::AlignedBox3d::CornerType>(c)) - target_);
    const double half[2] = {0.5 * usable_w, 0.5 * usable_h};
    for (int axis = 0; axis < 2; ++axis) {
      const double denominator = std::abs(q[axis]) * k + half[axis] * q.z();
      if (denominator > 0.0) scale_ = std::min(scale_, half[axis] * k / denominator);
    }
    if (q.z() > 0.0) scale_ = std::min(scale_, k / (1.05 * q.z()));
  }
}

void Camera::SetFieldOfView(double degrees) {
  fov_deg_ = degrees > 0.0 ? std::clamp(degrees, 5.0, 120.0) : 0.0;
}

double Camera::EyeDistance() const {
  return 0.5 * height_ / scale_ / std::tan(0.5 * fov_deg_ * kDegree);
}

void Camera::NearFar(double* near, double* far) const {
  const double d = EyeDistance();
  *far = d + depth_half_;
  *near = std::max(d - depth_half_, 0.01 * d);
}

double Camera::SizeScale() const { return perspective() ? scale_ * EyeDistance() : scale_; }

Eigen::Vector3d Camera::ToCamera(const Eigen::Vector3d& world) const {
  return axes_ * (to_zup_ * world - target_);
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
  Eigen::Matrix4d to_camera = Eigen::Matrix4d::Identity();
  to_camera.topLeftCorner<3, 3>() = rot;
  to_camera.topRightCorner<3, 1>() = offset;
  Eigen::Matrix4d projection = Eigen::Matrix4d::Zero();
  if (!perspective()) {
    projection(0, 0) = scale_ / (0.5 * width_);
    projection(1, 1) = scale_ / (0.5 * height_);
    projection(2, 2) = -1.0 / depth_half_;  // nearer (larger toward) -> smaller depth
    projection(3, 3) = 1.0;
  } else {
    // OpenGL's frustum about the eye at (0, 0, d) in camera coordinates: eye z = z - d.
    const double d = EyeDistance();
    double n = 0.0, f = 0.0;
    NearFar(&n, &f);
    const double a = -(f + n) / (f - n);
    const double b = -2.0 * f * n / (f - n);
    projection(0, 0) = d * scale_ / (0.5 * width_);
    projection(1, 1) = d * scale_ / (0.5 * height_);
    projection(2, 2) = a;
    projection(2, 3) = b - a * d;
    projection(3, 2) = -1.0;
    projection(3, 3) = d;
  }
  return (projection * to_camera).cast<float>();
}

Eigen::Vector3d Camera::Unproject(double x, double y) const {
  const Eigen::Vector3d zup = target_ + axes_.row(0).transpose() * ((x - 0.5 * width_) / scale_) -
                              axes_.row(1).transpose() * ((y - 0.5 * height_) / scale_);
  return to_zup_.transpose() * zup;
}

Eigen::Vector2d Camera::Project(const Eigen::Vector3d& world) const {
  const Eigen::Vector3d c = ToCamera(world);
  double pixels = scale_;
  if (perspective()) {
    const double d = EyeDistance();
    const double w = d - c.z();
    if (!(w > 0.0)) return Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
    pixels *= d / w;
  }
  return {0.5 * width_ + c.x() * pixels, 0.5 * height_ - c.y() * pixels};
}

double Camera::DepthOf(const Eigen::Vector3d& world) const {
  const double toward = ToCamera(world).z();
  if (!perspective()) return 0.5 * (1.0 - toward / depth_half_);
  const double d = EyeDistance();
  double n = 0.0, f = 0.0;
  NearFar(&n, &f);
  const double eye_z = toward - d;
  const double ndc = (-(f + n) / (f - n) * eye_z - 2.0 * f * n / (f - n)) / -eye_z;
  return 0.5 * (ndc + 1.0);
}

Eigen::Vector3d Camera::UnprojectDepth(double x, double y, double depth) const {
  if (!perspective()) {
    const double toward = (1.0 - 2.0 * depth) * depth_half_;
    return Unproject(x, y) + to_zup_.transpose() * axes_.row(2).transpose() * toward;
  }
  // The inverse of DepthOf along the ray through the pixel: ndc = (a z_eye + b) / -z_eye.
  const double d = EyeDistance();
  double n = 0.0, f = 0.0;
  NearFar(&n, &f);
  const double a = -(f + n) / (f - n);
  const double b = -2.0 * f * n / (f - n);
  const double eye_z = -b / (2.0 * depth - 1.0 + a);
  const double w = -eye_z;
  const Eigen::Vector3d c((x - 0.5 * width_) * w / (d * scale_),
                          (0.5 * height_ - y) * w / (d * scale_), eye_z + d);
  return to_zup_.transpose() * (target_ + axes_.transpose() * c);
}

Eigen::Vector3d Camera::ViewDirection() const {
  return -(to_zup_.transpose() * axes_.row(2).transpose());
}

}  // namespace scanclean::viewer
