// The volumetric brush of paper §5.1 under the pointer, without the window: the brush's depth
// from the surfels visible around the pointer, its size and rotation, the centres a drag sends
// requests at, and its outline for drawing.
#ifndef SCANCLEAN_CLIENT_VIEWER_BRUSH_CONTROL_H_
#define SCANCLEAN_CLIENT_VIEWER_BRUSH_CONTROL_H_

#include <Eigen/Core>
#include <optional>
#include <utility>
#include <vector>

#include "client/viewer/camera.h"
#include "server/core/brush.h"
#include "server/core/point_set.h"

namespace scanclean::viewer {

// A rectangle of a depth buffer: window depths in [0, 1] (0 nearest), 1 where nothing was
// drawn. Pixels are counted from the image's top-left corner, rows top first.
struct DepthWindow {
  int x0 = 0;
  int y0 = 0;
  int width = 0;
  int height = 0;
  std::vector<float> depth;  // width * height

  // The window of the pixels within `radius_px` of pixel position (x, y), clipped to a
  // `image_width` x `image_height` image (depth not filled in).
  static DepthWindow Around(double x, double y, double radius_px, int image_width,
                            int image_height);
};

// The brush depth of §5.1, "a robust mean of the depth values of all surfels visible around
// the mouse pointer": of the drawn pixels whose centres lie within `radius_px` of (x, y), the
// mean depth of those within three scaled median absolute deviations of the median (a stray
// surfel in front or a surface far behind, seen past a silhouette, does not move it).
// nullopt when fewer than `min_pixels` are drawn there.
std::optional<double> RobustDepth(const DepthWindow& window, double x, double y, double radius_px,
                                  int min_pixels = 4);

// Where the brush goes for the pointer at pixel (x, y): on the surface (the robust depth
// around the pointer) when `follow_surface` and there is one, else at the depth of
// `current` (moved in the plane facing the camera, "freely in space").
struct Placement {
  Eigen::Vector3d center = Eigen::Vector3d::Zero();
  bool on_surface = false;
};
Placement PlaceBrush(const Camera& camera, double x, double y, const DepthWindow& window,
                     double radius_px, bool follow_surface, const Eigen::Vector3d& current);

// The brush's axes turned to the camera's (x right, y up, z toward the eye).
Brush AlignToView(Brush brush, const Camera& camera);
// Turned by `radians` about the viewing direction (counter-clockwise on screen) or, with
// `about_right`, about the screen's horizontal axis (tilting its top away).
Brush RotateOnScreen(Brush brush, const Camera& camera, double radians, bool about_right = false);
// Every half extent times `factor` (`depth_only`: only the extent along the brush axis closest
// to the viewing direction), kept within [min_extent, max_extent].
Brush ResizeBrush(Brush brush, const Camera& camera, double factor, bool depth_only,
                  double min_extent, double max_extent);

// The centres a drag sends requests at: the first where the button went down, then one each
// time the brush has moved `spacing` from the last one sent, filling in evenly spaced centres
// along a jump (a fast pointer leaves no gaps), so that neighbouring brushes overlap.
class StrokeSampler {
 public:
  explicit StrokeSampler(double spacing) : spacing_(spacing > 0.0 ? spacing : 1.0) {}
  // The centres to send for the button going down at `c` (just `c`).
  std::vector<Eigen::Vector3d> Begin(const Eigen::Vector3d& c);
  // The centres to send for the brush having moved to `c`.
  std::vector<Eigen::Vector3d> MoveTo(const Eigen::Vector3d& c);
  double spacing() const { return spacing_; }

 private:
  double spacing_;
  std::optional<Eigen::Vector3d> last_;
};

// The spacing of a stroke's centres for `brush`: half its smallest half extent.
double StrokeSpacing(const Brush& brush);

// The brush's outline as line segments in world coordinates: a box's twelve edges, or an
// ellipsoid's three principal ellipses of `segments` segments each.
std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>> BrushOutline(const Brush& brush,
                                                                      int segments = 48);

// The ids of the live points of `set` inside `brush`, ascending: what the server's selection
// by the same brush takes from the same points (BrushVolume::Contains).
std::vector<PointId> IdsInBrush(const PointSet& set, const Brush& brush);

// A selection (ascending ids) after adding or subtracting ascending `ids`.
enum class SelectionChange { kAdd, kSubtract };
void ChangeSelection(SelectionChange change, const std::vector<PointId>& ids,
                     std::vector<PointId>* selection);

}  // namespace scanclean::viewer

#endif  // SCANCLEAN_CLIENT_VIEWER_BRUSH_CONTROL_H_
