#include "server/core/brush.h"

#include <cmath>
#include <string>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "server/core/status_util.h"

namespace scanclean {

absl::Status Validate(const Brush& brush) {
  if (!brush.center.allFinite()) return absl::InvalidArgumentError("brush centre must be finite");
  for (int i = 0; i < 3; ++i) {
    if (!std::isfinite(brush.half_extents[i]) || brush.half_extents[i] <= 0.0) {
      return absl::InvalidArgumentError(absl::StrCat("brush half extent ", std::string(1, "xyz"[i]),
                                                     " must be finite and > 0, got ",
                                                     brush.half_extents[i]));
    }
  }
  if (!brush.rotation.coeffs().allFinite() || brush.rotation.norm() < 1e-12) {
    return absl::InvalidArgumentError("brush rotation must be a finite, non-zero quaternion");
  }
  return absl::OkStatus();
}

absl::StatusOr<Brush> ParseBrush(std::string_view spec_in) {
  const absl::string_view spec = AbslView(spec_in);
  const std::size_t colon = spec.find(':');
  if (colon == std::string_view::npos) {
    return absl::InvalidArgumentError(absl::StrCat(
        "brush '", spec, "': expected box:cx,cy,cz,hx,hy,hz[,qw,qx,qy,qz] or ellipsoid:..."));
  }
  Brush brush;
  const absl::string_view kind = spec.substr(0, colon);
  if (kind == "box") {
    brush.shape = BrushShape::kBox;
  } else if (kind == "ellipsoid" || kind == "sphere") {
    brush.shape = BrushShape::kEllipsoid;
  } else {
    return absl::InvalidArgumentError(
        absl::StrCat("brush '", spec, "': unknown shape '", kind, "' (box or ellipsoid)"));
  }
  std::vector<double> v;
  for (absl::string_view part : absl::StrSplit(spec.substr(colon + 1), ',')) {
    double x = 0;
    if (!absl::SimpleAtod(part, &x)) {
      return absl::InvalidArgumentError(
          absl::StrCat("brush '", spec, "': '", part, "' is not a number"));
    }
    v.push_back(x);
  }
  if (kind == "sphere" && v.size() == 4) {  // sphere:cx,cy,cz,r
    v = {v[0], v[1], v[2], v[3], v[3], v[3]};
  }
  if (v.size() != 6 && v.size() != 10) {
    return absl::InvalidArgumentError(
        absl::StrCat("brush '", spec,
                     "': expected 6 numbers (centre, half extents) or 10 (plus a "
                     "quaternion w,x,y,z), got ",
                     v.size()));
  }
  brush.center = {v[0], v[1], v[2]};
  brush.half_extents = {v[3], v[4], v[5]};
  if (v.size() == 10) brush.rotation = Eigen::Quaterniond(v[6], v[7], v[8], v[9]);
  if (auto s = Validate(brush); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("brush '", spec, "': ", s.message()));
  }
  brush.rotation.normalize();
  return brush;
}

std::string FormatBrush(const Brush& brush) {
  const Eigen::Quaterniond& q = brush.rotation;
  return absl::StrCat(brush.shape == BrushShape::kBox ? "box:" : "ellipsoid:", brush.center.x(),
                      ",", brush.center.y(), ",", brush.center.z(), ",", brush.half_extents.x(),
                      ",", brush.half_extents.y(), ",", brush.half_extents.z(), ",", q.w(), ",",
                      q.x(), ",", q.y(), ",", q.z());
}

BrushVolume::BrushVolume(const Brush& brush, const Eigen::Vector3d& origin) : shape_(brush.shape) {
  const Eigen::Matrix3d rot = brush.rotation.normalized().toRotationMatrix();
  to_brush_ = brush.half_extents.cwiseInverse().asDiagonal() * rot.transpose();
  center_local_ = brush.center - origin;
  // Extent of the volume along each world axis.
  Eigen::Vector3d reach;
  for (int axis = 0; axis < 3; ++axis) {
    const Eigen::Vector3d row = rot.row(axis).transpose().cwiseProduct(brush.half_extents);
    reach[axis] = shape_ == BrushShape::kBox ? row.cwiseAbs().sum() : row.norm();
  }
  const Eigen::Vector3d lo = center_local_ - reach;
  const Eigen::Vector3d hi = center_local_ + reach;
  bounds_ =
      Eigen::AlignedBox3f(Eigen::Vector3f(std::nextafter(static_cast<float>(lo.x()), -INFINITY),
                                          std::nextafter(static_cast<float>(lo.y()), -INFINITY),
                                          std::nextafter(static_cast<float>(lo.z()), -INFINITY)),
                          Eigen::Vector3f(std::nextafter(static_cast<float>(hi.x()), INFINITY),
                                          std::nextafter(static_cast<float>(hi.y()), INFINITY),
                                          std::nextafter(static_cast<float>(hi.z()), INFINITY)));
}

double BrushVolume::NormalizedRadius(const Eigen::Vector3f& local) const {
  const Eigen::Vector3d q = to_brush_ * (local.cast<double>() - center_local_);
  return shape_ == BrushShape::kBox ? q.cwiseAbs().maxCoeff() : q.norm();
}

bool BrushVolume::Contains(const Eigen::Vector3f& local) const {
  const Eigen::Vector3d q = to_brush_ * (local.cast<double>() - center_local_);
  return shape_ == BrushShape::kBox ? q.cwiseAbs().maxCoeff() <= 1.0 : q.squaredNorm() <= 1.0;
}

}  // namespace scanclean
