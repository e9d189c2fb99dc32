// The viewer's OpenGL 3.3 splat renderer: surfels as discs oriented by their normals, lit by a
// headlight, with a point budget per frame.
#ifndef SCANCLEAN_CLIENT_VIEWER_SPLAT_VIEW_H_
#define SCANCLEAN_CLIENT_VIEWER_SPLAT_VIEW_H_

#include <GLFW/glfw3.h>

#include <cstddef>
#include <functional>
#include <span>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "client/render/image.h"
#include "client/render/splat_renderer.h"
#include "client/viewer/brush_control.h"
#include "client/viewer/camera.h"
#include "server/core/point_set.h"

namespace scanclean::viewer {

struct SplatStyle {
  render::ColorBy color_by;
  render::UpAxis up = render::UpAxis::kZ;
  // Points drawn per frame at most; above it an evenly strided subset is drawn with discs
  // enlarged by sqrt(live / drawn) so that the surface stays closed.
  std::size_t point_budget = 1'000'000;
  double splat_scale = 1.0;  // multiplies every disc radius
};

// A linked shader program (InternalError with the compiler's log).
absl::StatusOr<GLuint> LinkProgram(const char* vertex, const char* fragment, const char* what);

// Fills `window->depth` from the depth buffer of the bound framebuffer, an image
// `image_height` pixels high (GL counts rows from the bottom, the window from the top).
void ReadDepth(int image_height, DepthWindow* window);

// Needs a current OpenGL 3.3 core context for its whole life.
class SplatView {
 public:
  SplatView() = default;
  ~SplatView();
  SplatView(const SplatView&) = delete;
  SplatView& operator=(const SplatView&) = delete;

  // Compiles the shaders and creates the buffers.
  absl::Status Init();
  // Rebuilds the vertex buffer from the live points of `set`, the ids of `marks` in their
  // colours (render::ColorPoints). InvalidArgument for a colouring the points lack.
  absl::Status Upload(const PointSet& set, const SplatStyle& style,
                      std::span<const render::IdMark> marks = {});
  // Forgets the disc radius estimated from the points (for a new session). The estimate is
  // made once per session, so that a picture does not change outside the edited region.
  void ResetSpacing() { spacing_ = 0.0f; }
  // Draws into the bound framebuffer, whose viewport must be the camera's image.
  void Draw(const Camera& camera) const;
  // Draws into an offscreen framebuffer of the camera's size and reads it back; `overlay`
  // (if given) draws over the splats first.
  absl::StatusOr<render::Image> Capture(const Camera& camera, Rgba background,
                                        const std::function<void()>& overlay = {}) const;
  // Draws offscreen and reads the depth under `window` (what the pointer sees in a window).
  absl::Status CaptureDepth(const Camera& camera, DepthWindow* window) const;

  // Draws `frames` frames offscreen, each finished (glFinish), and returns their durations in
  // milliseconds: the frame time of the splats alone, for benchmarks.
  absl::StatusOr<std::vector<double>> TimeFrames(const Camera& camera, Rgba background,
                                                 int frames) const;

  std::size_t live_points() const { return live_; }
  // The largest disc radius drawn, world units (0 before an upload).
  double max_radius() const { return max_radius_; }
  std::size_t drawn_points() const { return count_; }
  const std::string& color_note() const { return color_note_; }

 private:
  GLuint program_ = 0;
  GLuint vao_ = 0;
  GLuint vbo_ = 0;
  GLint u_clip_ = -1, u_to_camera_ = -1, u_pixels_ = -1, u_max_size_ = -1, u_light_ = -1;
  float max_point_size_ = 64.0f;
  std::size_t count_ = 0;
  std::size_t live_ = 0;
  Eigen::Vector3d origin_ = Eigen::Vector3d::Zero();
  std::string color_note_;
  float spacing_ = 0.0f;  // median nearest-neighbour distance; 0: not estimated yet
  double max_radius_ = 0.0;
};

}  // namespace scanclean::viewer

#endif  // SCANCLEAN_CLIENT_VIEWER_SPLAT_VIEW_H_
