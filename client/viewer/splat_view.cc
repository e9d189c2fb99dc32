#include "client/viewer/splat_view.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/core/cell_size.h"

namespace scanclean::viewer {
namespace {

constexpr char kVertexShader[] = R"(#version 330 core
layout(location = 0) in vec3 a_position;
layout(location = 1) in vec3 a_normal;
layout(location = 2) in vec4 a_color;
layout(location = 3) in float a_radius;
uniform mat4 u_clip;
uniform mat3 u_to_camera;
uniform float u_size_scale;
uniform float u_max_size;
out vec3 v_normal;
out vec4 v_color;
void main() {
  gl_Position = u_clip * vec4(a_position, 1.0);
  // Pixels per world unit at this depth: constant in an orthographic view (w = 1).
  gl_PointSize = clamp(2.0 * a_radius * u_size_scale / gl_Position.w, 1.0, u_max_size);
  v_normal = u_to_camera * a_normal;
  v_color = a_color;
}
)";

// A disc of the sprite's radius in the plane of the normal: a fragment at sprite offset uv is
// on it when the point of that plane behind it lies within the radius. Without a normal
// (zero vector) the disc faces the screen and is not shaded.
constexpr char kFragmentShader[] = R"(#version 330 core
in vec3 v_normal;
in vec4 v_color;
uniform vec3 u_light;
out vec4 frag_color;
void main() {
  vec2 uv = gl_PointCoord * 2.0 - 1.0;
  uv.y = -uv.y;
  float shade = 1.0;
  float len = length(v_normal);
  if (len > 0.0) {
    vec3 n = v_normal / len;
    // Nearly edge-on discs keep a third of their width (they would vanish otherwise).
    float nz = abs(n.z) < 0.33 ? (n.z < 0.0 ? -0.33 : 0.33) : n.z;
    float dz = -(n.x * uv.x + n.y * uv.y) / nz;
    if (dot(uv, uv) + dz * dz > 1.0) discard;
    shade = 0.28 + 0.72 * abs(dot(n, u_light));
  } else if (dot(uv, uv) > 1.0) {
    discard;
  }
  frag_color = vec4(v_color.rgb * shade, 1.0);
}
)";

struct Vertex {
  float position[3];
  float normal[3];
  std::uint8_t color[4];
  float radius;
};
static_assert(sizeof(Vertex) == 32);

absl::StatusOr<GLuint> CompileShader(GLenum type, const char* source, const char* what) {
  const GLuint shader = glCreateShader(type);
  glShaderSource(shader, 1, &source, nullptr);
  glCompileShader(shader);
  GLint ok = 0;
  glGetShaderiv(shader, GL_COMPILE_STATUS, &ok);
  if (!ok) {
    char log[2048] = {};
    glGetShaderInfoLog(shader, sizeof(log), nullptr, log);
    glDeleteShader(shader);
    return absl::InternalError(absl::StrCat(what, " shader does not compile: ", log));
  }
  return shader;
}

}  // namespace

absl::StatusOr<GLuint> LinkProgram(const char* vertex, const char* fragment, const char* what) {
  absl::StatusOr<GLuint> vs = CompileShader(GL_VERTEX_SHADER, vertex, what);
  if (!vs.ok()) return vs.status();
  absl::StatusOr<GLuint> fs = CompileShader(GL_FRAGMENT_SHADER, fragment, what);
  if (!fs.ok()) {
    glDeleteShader(*vs);
    return fs.status();
  }
  const GLuint program = glCreateProgram();
  glAttachShader(program, *vs);
  glAttachShader(program, *fs);
  glLinkProgram(program);
  glDeleteShader(*vs);
  glDeleteShader(*fs);
  GLint ok = 0;
  glGetProgramiv(program, GL_LINK_STATUS, &ok);
  if (!ok) {
    glDeleteProgram(program);
    return absl::InternalError(absl::StrCat(what, " shaders do not link"));
  }
  return program;
}

SplatView::~SplatView() {
  if (vbo_ != 0) glDeleteBuffers(1, &vbo_);
  if (vao_ != 0) glDeleteVertexArrays(1, &vao_);
  if (program_ != 0) glDeleteProgram(program_);
}

absl::Status SplatView::Init() {
  absl::StatusOr<GLuint> program = LinkProgram(kVertexShader, kFragmentShader, "splat");
  if (!program.ok()) return program.status();
  program_ = *program;
  u_clip_ = glGetUniformLocation(program_, "u_clip");
  u_to_camera_ = glGetUniformLocation(program_, "u_to_camera");
  u_pixels_ = glGetUniformLocation(program_, "u_size_scale");
  u_max_size_ = glGetUniformLocation(program_, "u_max_size");
  u_light_ = glGetUniformLocation(program_, "u_light");
  GLfloat range[2] = {1.0f, 64.0f};
  glGetFloatv(GL_POINT_SIZE_RANGE, range);
  max_point_size_ = std::max(1.0f, range[1]);

  glGenVertexArrays(1, &vao_);
  glGenBuffers(1, &vbo_);
  glBindVertexArray(vao_);
  glBindBuffer(GL_ARRAY_BUFFER, vbo_);
  const auto at = [](std::size_t offset) { return reinterpret_cast<const void*>(offset); };
  glEnableVertexAttribArray(0);
  glVertexAttribPointer(0, 3, GL_FLOAT, GL_FALSE, sizeof(Vertex), at(offsetof(Vertex, position)));
  glEnableVertexAttribArray(1);
  glVertexAttribPointer(1, 3, GL_FLOAT, GL_FALSE, sizeof(Vertex), at(offsetof(Vertex, normal)));
  glEnableVertexAttribArray(2);
  glVertexAttribPointer(2, 4, GL_UNSIGNED_BYTE, GL_TRUE, sizeof(Vertex),
                        at(offsetof(Vertex, color)));
  glEnableVertexAttribArray(3);
  glVertexAttribPointer(3, 1, GL_FLOAT, GL_FALSE, sizeof(Vertex), at(offsetof(Vertex, radius)));
  glBindVertexArray(0);
  return absl::OkStatus();
}

absl::Status SplatView::Upload(const PointSet& set, const SplatStyle& style,
                               std::span<const render::IdMark> marks) {
  live_ = set.size();
  std::vector<Slot> slots;
  const std::size_t budget = std::max<std::size_t>(1, style.point_budget);
  const std::size_t stride = live_ > budget ? (live_ + budget - 1) / budget : 1;
  slots.reserve(live_ / stride + 1);
  std::size_t k = 0;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (!set.is_live(s)) continue;
    if (k++ % stride == 0) slots.push_back(s);
  }
  absl::StatusOr<render::PointColors> colors =
      render::ColorPoints(set, slots, style.color_by, style.up, std::nullopt, marks);
  if (!colors.ok()) return colors.status();
  color_note_ = colors->note;

  // Disc radius: the radius column where there is one, else 1.75 times the median
  // nearest-neighbour distance (EstimateCellSize / kCellSizeFactor): range scans are sampled
  // densely along their rows and more sparsely across them, and the median sees the rows, so
  // discs of that radius alone leave gaps between the rows of oblique surfaces.
  constexpr float kRadiusPerSpacing = 1.75f;
  if (spacing_ <= 0.0f && set.size() > 1) {
    spacing_ = kRadiusPerSpacing * EstimateCellSize(set) / kCellSizeFactor;
  }
  const float spacing = spacing_ > 0.0f ? spacing_ : 1.0f;
  const float enlarge =
      static_cast<float>(std::sqrt(static_cast<double>(stride)) * style.splat_scale);
  std::vector<Vertex> vertices(slots.size());
  const auto positions = set.positions();
  for (std::size_t i = 0; i < slots.size(); ++i) {
    const Slot s = slots[i];
    Vertex& v = vertices[i];
    std::memcpy(v.position, positions[s].data(), sizeof(v.position));
    if (set.has_normals()) {
      std::memcpy(v.normal, set.normals()[s].data(), sizeof(v.normal));
    } else {
      v.normal[0] = v.normal[1] = v.normal[2] = 0.0f;
    }
    const Rgba c = colors->colors[i];
    v.color[0] = c.r;
    v.color[1] = c.g;
    v.color[2] = c.b;
    v.color[3] = 255;
    const float r = set.has_radii() && set.radii()[s] > 0.0f ? set.radii()[s] : spacing;
    v.radius = r * enlarge;
  }
  origin_ = set.origin();
  count_ = vertices.size();
  max_radius_ = 0.0;
  for (const Vertex& v : vertices) max_radius_ = std::max(max_radius_, double{v.radius});
  glBindBuffer(GL_ARRAY_BUFFER, vbo_);
  glBufferData(GL_ARRAY_BUFFER, static_cast<GLsizeiptr>(vertices.size() * sizeof(Vertex)),
               vertices.data(), GL_DYNAMIC_DRAW);
  glBindBuffer(GL_ARRAY_BUFFER, 0);
  return absl::OkStatus();
}

void SplatView::Draw(const Camera& camera) const {
  if (count_ == 0) return;
  glEnable(GL_DEPTH_TEST);
  glDepthFunc(GL_LESS);
  glEnable(GL_PROGRAM_POINT_SIZE);
  glDisable(GL_BLEND);
  glUseProgram(program_);
  const Eigen::Matrix4f clip = camera.LocalToClip(origin_);
  const Eigen::Matrix3f to_camera = camera.WorldToCamera().cast<float>();
  glUniformMatrix4fv(u_clip_, 1, GL_FALSE, clip.data());  // Eigen is column-major, as GL
  glUniformMatrix3fv(u_to_camera_, 1, GL_FALSE, to_camera.data());
  glUniform1f(u_pixels_, static_cast<float>(camera.SizeScale()));
  glUniform1f(u_max_size_, max_point_size_);
  // A headlight a little above and left of the eye, as the software renderer's.
  const Eigen::Vector3f light = Eigen::Vector3f(-0.25f, 0.35f, 1.0f).normalized();
  glUniform3f(u_light_, light.x(), light.y(), light.z());
  glBindVertexArray(vao_);
  glDrawArrays(GL_POINTS, 0, static_cast<GLsizei>(count_));
  glBindVertexArray(0);
  glUseProgram(0);
}

namespace {

// An offscreen colour + depth framebuffer, bound while it lives.
class Offscreen {
 public:
  Offscreen(int w, int h) {
    glGenFramebuffers(1, &fbo_);
    glBindFramebuffer(GL_FRAMEBUFFER, fbo_);
    glGenRenderbuffers(1, &color_);
    glBindRenderbuffer(GL_RENDERBUFFER, color_);
    glRenderbufferStorage(GL_RENDERBUFFER, GL_RGBA8, w, h);
    glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, GL_RENDERBUFFER, color_);
    glGenRenderbuffers(1, &depth_);
    glBindRenderbuffer(GL_RENDERBUFFER, depth_);
    glRenderbufferStorage(GL_RENDERBUFFER, GL_DEPTH_COMPONENT24, w, h);
    glFramebufferRenderbuffer(GL_FRAMEBUFFER, GL_DEPTH_ATTACHMENT, GL_RENDERBUFFER, depth_);
    complete_ = glCheckFramebufferStatus(GL_FRAMEBUFFER) == GL_FRAMEBUFFER_COMPLETE;
    glViewport(0, 0, w, h);
  }
  ~Offscreen() {
    glBindFramebuffer(GL_FRAMEBUFFER, 0);
    glDeleteRenderbuffers(1, &depth_);
    glDeleteRenderbuffers(1, &color_);
    glDeleteFramebuffers(1, &fbo_);
  }
  Offscreen(const Offscreen&) = delete;
  Offscreen& operator=(const Offscreen&) = delete;
  bool complete() const { return complete_; }

 private:
  GLuint fbo_ = 0, color_ = 0, depth_ = 0;
  bool complete_ = false;
};

void Clear(Rgba background) {
  glClearColor(background.r / 255.0f, background.g / 255.0f, background.b / 255.0f, 1.0f);
  glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT);
}

}  // namespace

void ReadDepth(int image_height, DepthWindow* window) {
  window->depth.assign(static_cast<std::size_t>(window->width) * window->height, 1.0f);
  if (window->width <= 0 || window->height <= 0) return;
  std::vector<float> rows(window->depth.size());
  glPixelStorei(GL_PACK_ALIGNMENT, 4);
  glReadPixels(window->x0, image_height - window->y0 - window->height, window->width,
               window->height, GL_DEPTH_COMPONENT, GL_FLOAT, rows.data());
  for (int y = 0; y < window->height; ++y) {  // GL rows run bottom to top
    std::memcpy(&window->depth[static_cast<std::size_t>(y) * window->width],
                &rows[static_cast<std::size_t>(window->height - 1 - y) * window->width],
                sizeof(float) * window->width);
  }
}

absl::Status SplatView::CaptureDepth(const Camera& camera, DepthWindow* window) const {
  Offscreen target(camera.width(), camera.height());
  if (!target.complete()) return absl::InternalError("cannot create the framebuffer");
  Clear(Rgba{0, 0, 0, 255});
  Draw(camera);
  ReadDepth(camera.height(), window);
  return absl::OkStatus();
}

absl::StatusOr<render::Image> SplatView::Capture(const Camera& camera, Rgba background,
                                                 const std::function<void()>& overlay) const {
  const int w = camera.width();
  const int h = camera.height();
  Offscreen target(w, h);
  if (!target.complete()) {
    return absl::InternalError(absl::StrCat("cannot create a ", w, "x", h, " framebuffer"));
  }
  Clear(background);
  Draw(camera);
  if (overlay) overlay();
  std::vector<std::uint8_t> rows(static_cast<std::size_t>(w) * h * 3);
  glPixelStorei(GL_PACK_ALIGNMENT, 1);
  glReadPixels(0, 0, w, h, GL_RGB, GL_UNSIGNED_BYTE, rows.data());
  render::Image image;
  image.width = w;
  image.height = h;
  image.rgb.resize(rows.size());
  const std::size_t row_bytes = static_cast<std::size_t>(w) * 3;
  for (int y = 0; y < h; ++y) {  // GL rows run bottom to top
    std::memcpy(&image.rgb[static_cast<std::size_t>(y) * row_bytes],
                &rows[static_cast<std::size_t>(h - 1 - y) * row_bytes], row_bytes);
  }
  return image;
}

absl::StatusOr<std::vector<double>> SplatView::TimeFrames(const Camera& camera, Rgba background,
                                                          int frames) const {
  Offscreen target(camera.width(), camera.height());
  if (!target.complete()) return absl::InternalError("cannot create the framebuffer");
  std::vector<double> ms;
  for (int i = 0; i < frames; ++i) {
    const auto start = std::chrono::steady_clock::now();
    Clear(background);
    Draw(camera);
    glFinish();
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start)
                     .count());
  }
  return ms;
}

}  // namespace scanclean::viewer
