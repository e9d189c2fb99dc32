#include "client/viewer/viewer_app.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <thread>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "backends/imgui_impl_glfw.h"
#include "backends/imgui_impl_opengl3.h"
#include "client/lib/edit_stream.h"
#include "imgui.h"

namespace scanclean::viewer {
namespace {

const Rgba kBackground{250, 250, 250, 255};  // as `scanclean render`

absl::Status NeedWords(const ScriptLine& line, std::size_t count, const char* usage) {
  if (line.words.size() != count) {
    return absl::InvalidArgumentError(absl::StrCat("expected '", usage, "'"));
  }
  return absl::OkStatus();
}

}  // namespace

ViewerApp::~ViewerApp() {
  watch_.reset();
  splats_.reset();
  if (imgui_ready_) {
    ImGui_ImplOpenGL3_Shutdown();
    ImGui_ImplGlfw_Shutdown();
    ImGui::DestroyContext();
  }
  if (window_ != nullptr) glfwDestroyWindow(window_);
  glfwTerminate();
  local_server_.reset();
}

absl::Status ViewerApp::Init(const ViewerOptions& options) {
  options_ = options;
  absl::StatusOr<render::View> view = render::ParseView(options.view);
  if (!view.ok()) return view.status();
  view_ = *view;
  absl::StatusOr<render::UpAxis> up = render::ParseUpAxis(options.up);
  if (!up.ok()) return up.status();
  style_.up = *up;
  absl::StatusOr<render::ColorBy> color = render::ParseColorBy(options.color);
  if (!color.ok()) return color.status();
  style_.color_by = *color;
  style_.point_budget = options.point_budget;

  if (!glfwInit()) {
    return absl::UnavailableError("cannot initialise GLFW (is there a display? try xvfb-run)");
  }
  glfwWindowHint(GLFW_CONTEXT_VERSION_MAJOR, 3);
  glfwWindowHint(GLFW_CONTEXT_VERSION_MINOR, 3);
  glfwWindowHint(GLFW_OPENGL_PROFILE, GLFW_OPENGL_CORE_PROFILE);
  glfwWindowHint(GLFW_OPENGL_FORWARD_COMPAT, GLFW_TRUE);
  glfwWindowHint(GLFW_VISIBLE, options.hidden ? GLFW_FALSE : GLFW_TRUE);
  window_ = glfwCreateWindow(options.width, options.height, "scanclean-viewer", nullptr, nullptr);
  if (window_ == nullptr) {
    return absl::UnavailableError("cannot create an OpenGL 3.3 core window");
  }
  glfwMakeContextCurrent(window_);
  glfwSwapInterval(options.hidden ? 0 : 1);
  splats_ = std::make_unique<SplatView>();
  if (absl::Status s = splats_->Init(); !s.ok()) return s;
  camera_ = Camera::Fit(view_, style_.up, Eigen::AlignedBox3d(), options.width, options.height);

  IMGUI_CHECKVERSION();
  ImGui::CreateContext();
  ImGui::GetIO().IniFilename = nullptr;
  ImGui::StyleColorsLight();
  ImGui_ImplGlfw_InitForOpenGL(window_, true);
  ImGui_ImplOpenGL3_Init("#version 330 core");
  imgui_ready_ = true;
  return absl::OkStatus();
}

absl::Status ViewerApp::Connect(const std::string& target, const std::string& session) {
  watch_.reset();
  channel_ = client::Connect(target);
  absl::StatusOr<client::SessionHandle> handle = client::SessionHandle::Open(channel_, session);
  if (!handle.ok()) return handle.status();
  session_ = *std::move(handle);
  absl::StatusOr<v1::SessionInfo> info = session_->Info();
  if (!info.ok()) return info.status();
  expected_version_ = info->version();
  watch_ = std::make_unique<client::WatchStream>(channel_, session_->id());
  shown_any_ = false;
  camera_fitted_ = false;
  splats_->ResetSpacing();
  return absl::OkStatus();
}

absl::Status ViewerApp::Open(const std::string& path) {
  if (channel_ == nullptr) {
    absl::StatusOr<std::unique_ptr<LocalServer>> server =
        LocalServer::Start(FindServerBinary(options_.server_binary));
    if (!server.ok()) return server.status();
    local_server_ = *std::move(server);
    channel_ = client::Connect(local_server_->target());
  }
  absl::StatusOr<client::SessionHandle> handle = client::SessionHandle::UploadFile(
      channel_, path, std::filesystem::path(path).stem().string());
  if (!handle.ok()) return handle.status();
  const std::string id = handle->id();
  watch_.reset();
  session_ = *std::move(handle);
  absl::StatusOr<v1::SessionInfo> info = session_->Info();
  if (!info.ok()) return info.status();
  expected_version_ = info->version();
  watch_ = std::make_unique<client::WatchStream>(channel_, id);
  shown_any_ = false;
  camera_fitted_ = false;
  splats_->ResetSpacing();
  return absl::OkStatus();
}

absl::Status ViewerApp::Refresh(bool force) {
  if (watch_ == nullptr) return absl::OkStatus();
  absl::Status status = absl::OkStatus();
  watch_->WithReplica([&](const client::Replica& replica) {
    if (!replica.ready()) return;
    if (!force && !style_dirty_ && shown_any_ && replica.version() == shown_version_) return;
    status = splats_->Upload(replica.points(), style_, highlighted_);
    shown_version_ = replica.version();
    shown_any_ = true;
    style_dirty_ = false;
  });
  if (shown_any_ && !camera_fitted_) FitCamera();
  return status;
}

absl::Status ViewerApp::Sync() {
  if (watch_ == nullptr) return absl::FailedPreconditionError("no session (connect or open first)");
  const auto deadline = std::chrono::steady_clock::now() + options_.wait_timeout;
  for (;;) {
    bool caught_up = false;
    watch_->WithReplica([&](const client::Replica& replica) {
      caught_up = replica.ready() && replica.version() >= expected_version_;
    });
    if (caught_up) break;
    if (watch_->ended()) {
      return absl::UnavailableError(
          absl::StrCat("the watch stream ended: ", watch_->status().ToString()));
    }
    if (std::chrono::steady_clock::now() > deadline) {
      return absl::DeadlineExceededError(absl::StrCat("the replica did not reach version ",
                                                      expected_version_, " within ",
                                                      options_.wait_timeout.count(), " ms"));
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  return Refresh(false);
}

Eigen::AlignedBox3d ViewerApp::ReplicaBounds() const {
  Eigen::AlignedBox3d box;
  if (watch_ != nullptr) {
    watch_->WithReplica([&](const client::Replica& r) { box = render::WorldBounds(r.points()); });
  }
  return box;
}

void ViewerApp::FitCamera() {
  camera_ = Camera::Fit(view_, style_.up, ReplicaBounds(), camera_.width(), camera_.height());
  camera_fitted_ = true;
}

absl::Status ViewerApp::ApplyTool(const std::string& tool,
                                  const client::SessionHandle::Params& params,
                                  const client::Scope& scope) {
  if (!session_.has_value()) {
    return absl::FailedPreconditionError("no session (connect or open first)");
  }
  absl::StatusOr<client::ToolResult> result = session_->Apply(tool, params, scope);
  if (!result.ok()) return result.status();
  expected_version_ = std::max(expected_version_, result->version);
  status_line_ = absl::StrFormat("%s: -%d ~%d +%d, version %d", tool, result->removed,
                                 result->changed, result->added, result->version);
  return absl::OkStatus();
}

absl::Status ViewerApp::Execute(const ScriptLine& line, bool* quit) {
  const std::vector<std::string>& w = line.words;
  const std::string& verb = w[0];
  if (verb == "connect") {
    if (absl::Status s = NeedWords(line, 3, "connect HOST:PORT SESSION"); !s.ok()) return s;
    return Connect(w[1], w[2]);
  }
  if (verb == "open") {
    if (absl::Status s = NeedWords(line, 2, "open FILE"); !s.ok()) return s;
    return Open(w[1]);
  }
  if (verb == "size") {
    if (absl::Status s = NeedWords(line, 2, "size WxH"); !s.ok()) return s;
    absl::StatusOr<std::pair<int, int>> size = render::ParseSize(w[1]);
    if (!size.ok()) return size.status();
    camera_.Resize(size->first, size->second);
    if (camera_fitted_) FitCamera();
    return absl::OkStatus();
  }
  if (verb == "view") {
    if (absl::Status s = NeedWords(line, 2, "view front|back|left|right|top|bottom|iso|AZ,EL");
        !s.ok()) {
      return s;
    }
    absl::StatusOr<render::View> view = render::ParseView(w[1]);
    if (!view.ok()) return view.status();
    view_ = *view;
    if (absl::Status s = Sync(); !s.ok()) return s;
    FitCamera();
    return absl::OkStatus();
  }
  if (verb == "up") {
    if (absl::Status s = NeedWords(line, 2, "up z|y"); !s.ok()) return s;
    absl::StatusOr<render::UpAxis> up = render::ParseUpAxis(w[1]);
    if (!up.ok()) return up.status();
    style_.up = *up;
    style_dirty_ = true;
    if (camera_fitted_) FitCamera();
    return absl::OkStatus();
  }
  if (verb == "color") {
    if (absl::Status s = NeedWords(line, 2, "color rgb|normal|height|attribute:NAME|...");
        !s.ok()) {
      return s;
    }
    absl::StatusOr<render::ColorBy> color = render::ParseColorBy(w[1]);
    if (!color.ok()) return color.status();
    style_.color_by = *color;
    style_dirty_ = true;
    if (watch_ == nullptr) return absl::OkStatus();
    return Sync();
  }
  if (verb == "budget") {
    std::size_t budget = 0;
    if (w.size() != 2 || !absl::SimpleAtoi(w[1], &budget) || budget < 1) {
      return absl::InvalidArgumentError("expected 'budget N' with N >= 1 points");
    }
    style_.point_budget = budget;
    style_dirty_ = true;
    return absl::OkStatus();
  }
  if (verb == "brush") {
    if (absl::Status s = NeedWords(line, 2, "brush box:...|ellipsoid:..."); !s.ok()) return s;
    absl::StatusOr<Brush> brush = ParseBrush(w[1]);
    if (!brush.ok()) return brush.status();
    brush_ = *brush;
    return absl::OkStatus();
  }
  if (verb == "stroke") {
    absl::StatusOr<StrokeSpec> stroke = ParseStroke(w);
    if (!stroke.ok()) return stroke.status();
    if (!session_.has_value()) {
      return absl::FailedPreconditionError("no session (connect or open first)");
    }
    // One request per step over one Edit stream, written without waiting for the answers.
    client::EditStream edits(*session_);
    for (int i = 0; i < stroke->steps; ++i) {
      Brush b = brush_;
      b.center = stroke->Center(i);
      absl::StatusOr<std::uint64_t> sent =
          edits.Send(stroke->tool, stroke->params, client::Scope::InBrush(b));
      if (!sent.ok()) return sent.status();
    }
    absl::StatusOr<std::vector<client::ToolResult>> results = edits.WaitAll(options_.wait_timeout);
    if (!results.ok()) return results.status();
    std::uint64_t removed = 0, changed = 0, added = 0;
    for (const client::ToolResult& r : *results) {
      expected_version_ = std::max(expected_version_, r.version);
      removed += r.removed;
      changed += r.changed;
      added += r.added;
    }
    status_line_ = absl::StrFormat("stroke %s: %d steps, -%d ~%d +%d", stroke->tool, stroke->steps,
                                   removed, changed, added);
    brush_.center = stroke->to;
    return absl::OkStatus();
  }
  if (verb == "tool") {
    if (w.size() < 2) return absl::InvalidArgumentError("expected 'tool TOOL [key=value...]'");
    absl::StatusOr<std::map<std::string, std::string>> params = ParseParams(w, 2);
    if (!params.ok()) return params.status();
    return ApplyTool(w[1], *params, client::Scope{});
  }
  if (verb == "wait-version") {
    std::uint64_t version = 0;
    if (w.size() != 2 || !absl::SimpleAtoi(w[1], &version)) {
      return absl::InvalidArgumentError("expected 'wait-version N'");
    }
    expected_version_ = std::max(expected_version_, version);
    return Sync();
  }
  if (verb == "screenshot") {
    if (absl::Status s = NeedWords(line, 2, "screenshot FILE.png"); !s.ok()) return s;
    if (absl::Status s = Sync(); !s.ok()) return s;
    absl::StatusOr<render::Image> image = splats_->Capture(camera_, kBackground);
    if (!image.ok()) return image.status();
    return render::WritePng(*image, w[1]);
  }
  if (verb == "frames") {
    int frames = 0;
    if (w.size() != 2 || !absl::SimpleAtoi(w[1], &frames) || frames < 1 || frames > 10000) {
      return absl::InvalidArgumentError("expected 'frames N' with N in [1, 10000]");
    }
    if (absl::Status s = Sync(); !s.ok()) return s;
    absl::StatusOr<std::vector<double>> ms = splats_->TimeFrames(camera_, kBackground, frames);
    if (!ms.ok()) return ms.status();
    std::vector<double> sorted = *ms;
    std::sort(sorted.begin(), sorted.end());
    double sum = 0.0;
    for (double v : sorted) sum += v;
    absl::PrintF(
        "{\"frames\":%d,\"width\":%d,\"height\":%d,\"points\":%d,\"drawn\":%d,"
        "\"mean_ms\":%.2f,\"median_ms\":%.2f,\"max_ms\":%.2f}\n",
        frames, camera_.width(), camera_.height(), splats_->live_points(), splats_->drawn_points(),
        sum / frames, sorted[sorted.size() / 2], sorted.back());
    return absl::OkStatus();
  }
  if (verb == "quit") {
    *quit = true;
    return absl::OkStatus();
  }
  return absl::InvalidArgumentError(absl::StrCat(
      "unknown action '", verb,
      "' (connect, open, size, view, up, color, budget, brush, stroke, tool, wait-version, "
      "screenshot, frames, quit)"));
}

int ViewerApp::RunScript(const std::vector<ScriptLine>& lines) {
  for (const ScriptLine& line : lines) {
    bool quit = false;
    absl::Status s = Execute(line, &quit);
    if (!s.ok()) {
      absl::FPrintF(stderr, "scanclean-viewer: script line %d (%s): %s\n", line.number, line.text,
                    s.ToString());
      return 1;
    }
    if (quit) return 0;
  }
  return 0;
}

void ViewerApp::HandleInput() {
  ImGuiIO& io = ImGui::GetIO();
  double x = 0.0, y = 0.0;
  glfwGetCursorPos(window_, &x, &y);
  if (!io.WantCaptureMouse) {
    for (int button : {GLFW_MOUSE_BUTTON_LEFT, GLFW_MOUSE_BUTTON_RIGHT, GLFW_MOUSE_BUTTON_MIDDLE}) {
      if (drag_button_ < 0 && glfwGetMouseButton(window_, button) == GLFW_PRESS) {
        drag_button_ = button;
        drag_x_ = x;
        drag_y_ = y;
      }
    }
    if (io.MouseWheel != 0.0f) camera_.ZoomAt(x, y, std::pow(1.15, io.MouseWheel));
    if (io.MouseDoubleClicked[0]) FitCamera();
  }
  if (drag_button_ >= 0) {
    if (glfwGetMouseButton(window_, drag_button_) != GLFW_PRESS) {
      drag_button_ = -1;
    } else if (x != drag_x_ || y != drag_y_) {
      const bool pan = drag_button_ != GLFW_MOUSE_BUTTON_LEFT || io.KeyCtrl || io.KeyShift;
      if (pan) {
        camera_.Pan(x - drag_x_, y - drag_y_);
      } else {
        camera_.Orbit(drag_x_, drag_y_, x, y);
      }
      drag_x_ = x;
      drag_y_ = y;
    }
  }
  if (!io.WantCaptureKeyboard && ImGui::IsKeyPressed(GLFW_KEY_F, false)) FitCamera();
}

void ViewerApp::DrawUi() {
  ImGui::SetNextWindowPos(ImVec2(8, 8), ImGuiCond_FirstUseEver);
  ImGui::SetNextWindowSize(ImVec2(300, 0), ImGuiCond_FirstUseEver);
  ImGui::Begin("scanclean");
  if (session_.has_value()) {
    ImGui::Text("session %s", session_->name().c_str());
    ImGui::Text("version %llu, %zu points (%zu drawn)",
                static_cast<unsigned long long>(shown_version_), splats_->live_points(),
                splats_->drawn_points());
  } else {
    ImGui::TextUnformatted("no session");
  }
  ImGui::Text("frame %.1f ms", frame_ms_);
  static const char* kColorings[] = {"auto", "rgb", "normal", "height", "selection"};
  static int coloring = 0;
  if (ImGui::Combo("colour", &coloring, kColorings, IM_ARRAYSIZE(kColorings))) {
    absl::StatusOr<render::ColorBy> c = render::ParseColorBy(kColorings[coloring]);
    if (c.ok()) {
      style_.color_by = *c;
      style_dirty_ = true;
    }
  }
  int budget_k = static_cast<int>(style_.point_budget / 1000);
  if (ImGui::SliderInt("budget (k)", &budget_k, 10, 4000)) {
    style_.point_budget = static_cast<std::size_t>(budget_k) * 1000;
    style_dirty_ = true;
  }
  if (ImGui::Button("fit (F)")) FitCamera();
  ImGui::SameLine();
  for (const char* v : {"front", "top", "iso"}) {
    ImGui::SameLine();
    if (ImGui::Button(v)) {
      view_ = *render::ParseView(v);
      FitCamera();
    }
  }
  if (!status_line_.empty()) ImGui::TextWrapped("%s", status_line_.c_str());
  ImGui::TextDisabled("left: orbit, right/middle: pan, wheel: zoom");
  ImGui::End();
}

void ViewerApp::Frame() {
  const auto start = std::chrono::steady_clock::now();
  glfwPollEvents();
  int fw = 0, fh = 0;
  glfwGetFramebufferSize(window_, &fw, &fh);
  if (fw != camera_.width() || fh != camera_.height()) camera_.Resize(fw, fh);
  if (absl::Status s = Refresh(false); !s.ok()) {
    status_line_ = s.ToString();
    style_.color_by = render::ColorBy{};
    style_dirty_ = true;
  }
  ImGui_ImplOpenGL3_NewFrame();
  ImGui_ImplGlfw_NewFrame();
  ImGui::NewFrame();
  HandleInput();
  DrawUi();
  ImGui::Render();
  glViewport(0, 0, fw, fh);
  glClearColor(kBackground.r / 255.0f, kBackground.g / 255.0f, kBackground.b / 255.0f, 1.0f);
  glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT);
  splats_->Draw(camera_);
  ImGui_ImplOpenGL3_RenderDrawData(ImGui::GetDrawData());
  glfwSwapBuffers(window_);
  frame_ms_ =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
}

int ViewerApp::RunInteractive(const std::function<bool()>& stop) {
  while (!glfwWindowShouldClose(window_) && !stop()) Frame();
  return 0;
}

}  // namespace scanclean::viewer
