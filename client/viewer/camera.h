// The viewer's camera: orthographic (framed like `scanclean render`) or perspective, moved by
// a trackball.
#ifndef SCANCLEAN_CLIENT_VIEWER_CAMERA_H_
#define SCANCLEAN_CLIENT_VIEWER_CAMERA_H_

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "client/render/splat_renderer.h"

namespace scanclean::viewer {

// Camera over world coordinates. The frame follows client/render: world coordinates are
// first turned into the renderer's z-up frame (UpAxis), where the camera has orthonormal axes
// right, up and toward (from the target to the eye). A fitted orthographic camera projects
// every point to the same pixel as RenderPoints with the same view, size, up axis and margin,
// so the two pictures overlay.
//
// Perspective keeps the same parameters: the plane through the target facing the camera is
// drawn at `pixels_per_unit` either way, and the eye lies on the toward axis at the distance
// where the vertical field of view spans the image's height on that plane. Zooming moves the
// eye toward the point under the cursor (a dolly); panning moves that plane with the cursor.
class Camera {
 public:
  // Looks along `view` at `world_box`, scaled so that its eight corners fit the image with
  // `margin` (a share of each side) free, as RenderPoints does; `field_of_view` as
  // SetFieldOfView (0: orthographic).
  static Camera Fit(const render::View& view, render::UpAxis up,
                    const Eigen::AlignedBox3d& world_box, int width, int height,
                    double field_of_view = 0.0, double margin = 0.04);

  // Perspective with a vertical field of view of `degrees` (clamped to [5, 120]); 0 (or
  // less): orthographic. Keeps the target and the scale on its plane. Re-fit to frame a box
  // as the new projection sees it.
  void SetFieldOfView(double degrees);
  // Keeps the direction, re-frames `world_box` (in perspective, so that every corner is in
  // the image).
  void FitTo(const Eigen::AlignedBox3d& world_box, double margin = 0.04);
  // Changes the image size, keeping the scale and the target at the image centre.
  void Resize(int width, int height);
  // Trackball: rotates about the target by the drag from pixel (x0, y0) to (x1, y1), as if
  // the scene were a ball under the cursor (a drag across the image's height turns ~180°).
  void Orbit(double x0, double y0, double x1, double y1);
  // Moves the scene with the cursor by (dx, dy) pixels.
  void Pan(double dx, double dy);
  // Scales by `factor` (> 1 zooms in) keeping the world point under pixel (x, y) in place.
  void ZoomAt(double x, double y, double factor);

  // Clip coordinates of a point given relative to `origin` (a PointSet's local frame):
  // clip = matrix * (local, 1). Depth covers the fitted bounds with room to orbit; in
  // perspective, from just before the eye (or the bounds' near side) to their far side.
  Eigen::Matrix4f LocalToClip(const Eigen::Vector3d& origin) const;
  // World directions -> camera frame (x right, y up, z toward the eye).
  Eigen::Matrix3d WorldToCamera() const;
  // The world point on the plane through the target facing the camera, under pixel (x, y)
  // (pixels from the top-left corner, centres at +0.5).
  Eigen::Vector3d Unproject(double x, double y) const;
  // World-space view direction (from the eye into the scene).
  Eigen::Vector3d ViewDirection() const;
  // The window depth in [0, 1] (as the depth buffer holds it, 0 nearest) of a world point,
  // and the world point under pixel (x, y) at window depth `depth`: inverses of each other.
  double DepthOf(const Eigen::Vector3d& world) const;
  // The pixel position (from the top-left corner) a world point projects to; NaN for a point
  // at or behind the eye.
  Eigen::Vector2d Project(const Eigen::Vector3d& world) const;
  Eigen::Vector3d UnprojectDepth(double x, double y, double depth) const;

  int width() const { return width_; }
  int height() const { return height_; }
  // Pixels per world unit on the target's plane.
  double pixels_per_unit() const { return scale_; }
  // Vertical field of view in degrees; 0 when orthographic.
  double field_of_view() const { return fov_deg_; }
  bool perspective() const { return fov_deg_ > 0.0; }
  // The size in pixels of a world length l at clip coordinate w is l * SizeScale() / w (w is
  // 1 throughout an orthographic view): what the splat shader sizes discs with.
  double SizeScale() const;

 private:
  Eigen::Matrix3d to_zup_ = Eigen::Matrix3d::Identity();  // world -> z-up frame
  Eigen::Matrix3d axes_ = Eigen::Matrix3d::Identity();    // rows: right, up, toward (z-up)
  Eigen::Vector3d target_ = Eigen::Vector3d::Zero();      // z-up frame
  double scale_ = 1.0;                                    // pixels per world unit
  double depth_half_ = 1.0;                               // world units either side of target
  double fov_deg_ = 0.0;                                  // 0: orthographic
  int width_ = 1;
  int height_ = 1;

  // Perspective: the distance from the eye to the target, and the near and far planes.
  double EyeDistance() const;
  void NearFar(double* near, double* far) const;
  // A world point in camera coordinates relative to the target (x right, y up, z toward).
  Eigen::Vector3d ToCamera(const Eigen::Vector3d& world) const;
};

}  // namespace scanclean::viewer

#endif  // SCANCLEAN_CLIENT_VIEWER_CAMERA_H_
