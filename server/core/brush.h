// Brush: the volumetric selector of paper §5.1 — a box or an ellipsoid, freely rotated.
#ifndef SCANCLEAN_SERVER_CORE_BRUSH_H_
#define SCANCLEAN_SERVER_CORE_BRUSH_H_

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <string>
#include <string_view>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace scanclean {

enum class BrushShape { kBox, kEllipsoid };

// A brush volume in world coordinates (the scan's units).
struct Brush {
  BrushShape shape = BrushShape::kBox;
  Eigen::Vector3d center = Eigen::Vector3d::Zero();  // world units
  Eigen::Vector3d half_extents =
      Eigen::Vector3d::Ones();  // box half sizes or ellipsoid semi-axes, world units
  Eigen::Quaterniond rotation = Eigen::Quaterniond::Identity();  // brush frame -> world, unit
};

// Semi-axes must be finite and > 0, the centre finite, the rotation a finite non-zero
// quaternion (it is normalised on use).
absl::Status Validate(const Brush& brush);

// Parses "box:cx,cy,cz,hx,hy,hz[,qw,qx,qy,qz]" or "ellipsoid:cx,cy,cz,ax,ay,az[,qw,qx,qy,qz]".
absl::StatusOr<Brush> ParseBrush(std::string_view spec);
// The inverse of ParseBrush (full precision).
std::string FormatBrush(const Brush& brush);

// A brush prepared for tests against points of one PointSet (local frame relative to
// `origin`). Containment is evaluated in double precision; the boundary counts as inside.
class BrushVolume {
 public:
  BrushVolume(const Brush& brush, const Eigen::Vector3d& origin);

  bool Contains(const Eigen::Vector3f& local) const;
  // Signed-ish normalised radius: <= 1 inside (max-norm for boxes, ellipsoid norm otherwise).
  double NormalizedRadius(const Eigen::Vector3f& local) const;
  // Tight axis-aligned bounds of the volume in the local frame, padded by one float ulp.
  const Eigen::AlignedBox3f& local_bounds() const { return bounds_; }

 private:
  BrushShape shape_;
  Eigen::Matrix3d to_brush_;      // world axes -> brush axes, scaled by 1/half_extents
  Eigen::Vector3d center_local_;  // centre in the local frame
  Eigen::AlignedBox3f bounds_;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_BRUSH_H_
