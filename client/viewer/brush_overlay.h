// The brush drawn over the splats: its outline (BrushOutline) as lines, always visible.
#ifndef SCANCLEAN_CLIENT_VIEWER_BRUSH_OVERLAY_H_
#define SCANCLEAN_CLIENT_VIEWER_BRUSH_OVERLAY_H_

#include <GLFW/glfw3.h>

#include "absl/status/status.h"
#include "client/render/image.h"
#include "client/viewer/camera.h"
#include "server/core/brush.h"

namespace scanclean::viewer {

// Needs a current OpenGL 3.3 core context for its whole life.
class BrushOverlay {
 public:
  BrushOverlay() = default;
  ~BrushOverlay();
  BrushOverlay(const BrushOverlay&) = delete;
  BrushOverlay& operator=(const BrushOverlay&) = delete;

  absl::Status Init();
  // Draws the outline of `brush` into the bound framebuffer (viewport: the camera's image).
  void Draw(const Camera& camera, const Brush& brush, Rgba color) const;

 private:
  GLuint program_ = 0;
  GLuint vao_ = 0;
  GLuint vbo_ = 0;
  GLint u_clip_ = -1, u_color_ = -1;
};

}  // namespace scanclean::viewer

#endif  // SCANCLEAN_CLIENT_VIEWER_BRUSH_OVERLAY_H_
