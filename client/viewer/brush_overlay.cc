#include "client/viewer/brush_overlay.h"

#include <vector>

#include "client/viewer/brush_control.h"
#include "client/viewer/splat_view.h"

namespace scanclean::viewer {
namespace {

constexpr char kVertexShader[] = R"(#version 330 core
layout(location = 0) in vec3 a_position;
uniform mat4 u_clip;
void main() { gl_Position = u_clip * vec4(a_position, 1.0); }
)";

constexpr char kFragmentShader[] = R"(#version 330 core
uniform vec4 u_color;
out vec4 frag_color;
void main() { frag_color = u_color; }
)";

}  // namespace

BrushOverlay::~BrushOverlay() {
  if (vbo_ != 0) glDeleteBuffers(1, &vbo_);
  if (vao_ != 0) glDeleteVertexArrays(1, &vao_);
  if (program_ != 0) glDeleteProgram(program_);
}

absl::Status BrushOverlay::Init() {
  absl::StatusOr<GLuint> program = LinkProgram(kVertexShader, kFragmentShader, "brush");
  if (!program.ok()) return program.status();
  program_ = *program;
  u_clip_ = glGetUniformLocation(program_, "u_clip");
  u_color_ = glGetUniformLocation(program_, "u_color");
  glGenVertexArrays(1, &vao_);
  glGenBuffers(1, &vbo_);
  glBindVertexArray(vao_);
  glBindBuffer(GL_ARRAY_BUFFER, vbo_);
  glEnableVertexAttribArray(0);
  glVertexAttribPointer(0, 3, GL_FLOAT, GL_FALSE, 3 * sizeof(float), nullptr);
  glBindVertexArray(0);
  return absl::OkStatus();
}

void BrushOverlay::Draw(const Camera& camera, const Brush& brush, Rgba color) const {
  // Vertices relative to the brush centre, so that floats keep their precision far from the
  // origin.
  std::vector<float> vertices;
  for (const auto& [a, b] : BrushOutline(brush)) {
    for (const Eigen::Vector3d& p : {a, b}) {
      const Eigen::Vector3d local = p - brush.center;
      vertices.insert(vertices.end(), {static_cast<float>(local.x()), static_cast<float>(local.y()),
                                       static_cast<float>(local.z())});
    }
  }
  glDisable(GL_DEPTH_TEST);
  glUseProgram(program_);
  const Eigen::Matrix4f clip = camera.LocalToClip(brush.center);
  glUniformMatrix4fv(u_clip_, 1, GL_FALSE, clip.data());
  glUniform4f(u_color_, color.r / 255.0f, color.g / 255.0f, color.b / 255.0f, 1.0f);
  glBindVertexArray(vao_);
  glBindBuffer(GL_ARRAY_BUFFER, vbo_);
  glBufferData(GL_ARRAY_BUFFER, static_cast<GLsizeiptr>(vertices.size() * sizeof(float)),
               vertices.data(), GL_STREAM_DRAW);
  glDrawArrays(GL_LINES, 0, static_cast<GLsizei>(vertices.size() / 3));
  glBindBuffer(GL_ARRAY_BUFFER, 0);
  glBindVertexArray(0);
  glUseProgram(0);
  glEnable(GL_DEPTH_TEST);
}

}  // namespace scanclean::viewer
