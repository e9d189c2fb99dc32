#include "client/viewer/viewer_app.h"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <numbers>
#include <random>
#include <thread>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "backends/imgui_impl_glfw.h"
#include "backends/imgui_impl_opengl3.h"
#include "client/lib/connect.h"
#include "client/lib/edit_stream.h"
#include "client/viewer/viewer_look.h"
#include "imgui.h"
#include "proto/wire/wire_codec.h"
#include "server/core/scores.h"

namespace scanclean::viewer {

ViewerApp::~ViewerApp() {
  LeaveSession();
  stroke_.reset();
  watch_.reset();
  splats_.reset();
  overlay_.reset();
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
  overlay_ = std::make_unique<BrushOverlay>();
  if (absl::Status s = overlay_->Init(); !s.ok()) return s;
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
  LeaveSession();
  watch_.reset();
  // The command line's credentials, from the same environment (docs/security.md).
  absl::StatusOr<std::shared_ptr<grpc::Channel>> channel =
      client::Connect(target, client::FromEnvironment({}));
  if (!channel.ok()) return channel.status();
  channel_ = *std::move(channel);
  absl::StatusOr<client::SessionHandle> handle = client::SessionHandle::Open(channel_, session);
  if (!handle.ok()) return handle.status();
  session_ = *std::move(handle);
  return Joined();
}

absl::Status ViewerApp::Open(const std::string& path) {
  LeaveSession();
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
  watch_.reset();
  session_ = *std::move(handle);
  return Joined();
}

absl::Status ViewerApp::Joined() {
  stroke_.reset();
  presence_any_ = false;
  presence_brush_.reset();
  if (client_name_.empty()) {
    std::random_device random;
    client_name_ = absl::StrFormat("viewer-%d-%08x", static_cast<int>(getpid()), random());
    char host[256] = {};
    gethostname(host, sizeof(host) - 1);
    const char* user = std::getenv("USER");
    presence_label_ = absl::StrCat(user != nullptr ? user : "someone", "@", host);
    // Request ids no other client picks, so that the watch's progress events are ours.
    next_request_id_ = (static_cast<std::uint64_t>(random()) << 20) | 1;
  }
  session_->set_client(client_name_);
  absl::StatusOr<v1::SessionInfo> info = session_->Info();
  if (!info.ok()) return info.status();
  expected_version_ = info->version();
  watch_ = std::make_unique<client::WatchStream>(channel_, session_->id());
  shown_any_ = false;
  camera_fitted_ = false;
  splats_->ResetSpacing();
  selection_.clear();
  // The drag's actions: the eraser and the selection first, then every other tool that
  // takes a brush, as ListTools names them.
  stroke_actions_ = {"erase", kSelectAdd, kSelectSubtract};
  forms_.clear();
  run_.reset();
  preview_.reset();
  preview_ids_.clear();
  preview_asked_ = false;
  preview_on_ = false;
  outlier_cut_ = OutlierCut{false, SnapThreshold(OutlierCut{}.value)};
  if (absl::StatusOr<std::vector<v1::ToolDescription>> tools = client::ListTools(channel_);
      tools.ok()) {
    for (const v1::ToolDescription& tool : *tools) {
      forms_.emplace_back(tool);
      if (tool.name() == "erase") continue;
      for (const v1::ToolParam& param : tool.params()) {
        if (param.name() == "brush") stroke_actions_.push_back(tool.name());
      }
    }
  }
  stroke_action_ = 0;
  return absl::OkStatus();
}

absl::Status ViewerApp::Refresh(bool force) {
  if (watch_ == nullptr) return absl::OkStatus();
  absl::Status status = absl::OkStatus();
  watch_->WithReplica([&](const client::Replica& replica) {
    if (!replica.ready()) return;
    if (!force && !style_dirty_ && shown_any_ && replica.version() == shown_version_) return;
    const render::IdMark marks[] = {{preview_ids_, kPreviewColor}, {selection_, kSelectionColor}};
    status = splats_->Upload(replica.points(), style_, marks);
    shown_version_ = replica.version();
    shown_any_ = true;
    style_dirty_ = false;
  });
  if (shown_any_ && !camera_fitted_) FitCamera();
  return status;
}

absl::Status ViewerApp::Sync() {
  if (watch_ == nullptr) return absl::FailedPreconditionError("no session (connect or open first)");
  if (!calls_.WaitIdle(options_.wait_timeout)) {
    return absl::DeadlineExceededError("calls to the server did not finish in time");
  }
  if (absl::Status s = DrainCalls(); !s.ok()) return s;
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
  camera_ = Camera::Fit(view_, style_.up, ReplicaBounds(), camera_.width(), camera_.height(),
                        camera_.field_of_view());
  camera_fitted_ = true;
}

void ViewerApp::SetPerspective(bool on) { camera_.SetFieldOfView(on ? perspective_fov_ : 0.0); }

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

double ViewerApp::PointerRadiusPx() const {
  return std::clamp(brush_.half_extents.minCoeff() * camera_.pixels_per_unit(), 3.0, 32.0);
}

void ViewerApp::EnsureBrush() {
  if (brush_given_) return;
  const Eigen::AlignedBox3d box = ReplicaBounds();
  const double size = box.isEmpty() ? 1.0 : std::max(box.diagonal().norm(), 1e-9);
  brush_.shape = BrushShape::kEllipsoid;
  brush_.half_extents = Eigen::Vector3d::Constant(0.03 * size);
  brush_.center = box.isEmpty() ? Eigen::Vector3d::Zero() : Eigen::Vector3d(box.center());
  brush_ = AlignToView(brush_, camera_);
  brush_given_ = true;
}

Placement ViewerApp::MoveBrushTo(double x, double y, const DepthWindow& depth) {
  EnsureBrush();
  const Placement p =
      PlaceBrush(camera_, x, y, depth, PointerRadiusPx(), follow_surface_, brush_.center);
  brush_.center = p.center;
  return p;
}

absl::StatusOr<DepthWindow> ViewerApp::PointerDepth(double x, double y) {
  EnsureBrush();
  DepthWindow window =
      DepthWindow::Around(x, y, PointerRadiusPx(), camera_.width(), camera_.height());
  if (absl::Status s = splats_->CaptureDepth(camera_, &window); !s.ok()) return s;
  return window;
}

absl::Status ViewerApp::BeginStroke(const std::string& action,
                                    const client::SessionHandle::Params& params, double x, double y,
                                    const DepthWindow& depth) {
  if (!session_.has_value()) {
    return absl::FailedPreconditionError("no session (connect or open first)");
  }
  stroke_.reset();
  auto stroke = std::make_unique<Stroke>();
  stroke->action = action;
  stroke->params = params;
  if (action != kSelectAdd && action != kSelectSubtract) {
    stroke->edits = std::make_unique<client::EditStream>(*session_, next_request_id_);
  }
  MoveBrushTo(x, y, depth);
  stroke->sampler = StrokeSampler(StrokeSpacing(brush_));
  stroke_ = std::move(stroke);
  return SendAt(stroke_->sampler.Begin(brush_.center));
}

absl::Status ViewerApp::ContinueStroke(double x, double y, const DepthWindow& depth) {
  MoveBrushTo(x, y, depth);
  if (stroke_ == nullptr || stroke_->released) return absl::OkStatus();
  return SendAt(stroke_->sampler.MoveTo(brush_.center));
}

absl::Status ViewerApp::SendAt(const std::vector<Eigen::Vector3d>& centres) {
  for (const Eigen::Vector3d& c : centres) {
    Brush b = brush_;
    b.center = c;
    stroke_->centres.push_back(c);
    if (stroke_->edits == nullptr) {
      QueueSelect(stroke_->action == kSelectAdd ? client::SelectAction::kAdd
                                                : client::SelectAction::kSubtract,
                  b);
      continue;
    }
    absl::StatusOr<std::uint64_t> sent =
        stroke_->edits->Send(stroke_->action, stroke_->params, client::Scope::InBrush(b));
    if (!sent.ok()) return sent.status();
    next_request_id_ = *sent + 1;
  }
  return absl::OkStatus();
}

void ViewerApp::PollStroke() {
  if (stroke_ == nullptr || stroke_->edits == nullptr) {
    if (stroke_ != nullptr && stroke_->released) stroke_.reset();
    return;
  }
  expected_version_ = std::max(expected_version_, stroke_->edits->latest_version());
  if (!stroke_->released || stroke_->edits->answered() < stroke_->edits->sent()) return;
  if (absl::Status s = FinishStroke(); !s.ok()) status_line_ = s.ToString();
}

absl::Status ViewerApp::FinishStroke() {
  if (stroke_ == nullptr) return absl::OkStatus();
  std::unique_ptr<Stroke> stroke = std::move(stroke_);
  if (stroke->edits == nullptr) {
    status_line_ = absl::StrFormat("%s: %d brushes", stroke->action, stroke->centres.size());
    return absl::OkStatus();
  }
  absl::StatusOr<std::vector<client::ToolResult>> results =
      stroke->edits->WaitAll(options_.wait_timeout);
  if (!results.ok()) return results.status();
  const EditTotals totals = SumResults(*results);
  expected_version_ = std::max(expected_version_, totals.version);
  status_line_ =
      absl::StrFormat("%s: %d brushes, -%d ~%d +%d", stroke->action, stroke->centres.size(),
                      totals.removed, totals.changed, totals.added);
  return absl::OkStatus();
}

void ViewerApp::QueueSelect(client::SelectAction action, const Brush& brush) {
  if (!session_.has_value()) return;
  // The mirror: what the server's selection takes from the points it holds, which are the
  // replica's once it has caught up.
  if (action == client::SelectAction::kClear) {
    selection_.clear();
  } else if (watch_ != nullptr && action != client::SelectAction::kInvert) {
    std::vector<PointId> ids;
    watch_->WithReplica([&](const client::Replica& r) { ids = IdsInBrush(r.points(), brush); });
    ChangeSelection(
        action == client::SelectAction::kAdd ? SelectionChange::kAdd : SelectionChange::kSubtract,
        ids, &selection_);
  } else if (watch_ != nullptr) {
    std::vector<PointId> all;
    watch_->WithReplica([&](const client::Replica& r) { all = r.points().LiveIds(); });
    std::sort(all.begin(), all.end());
    std::vector<PointId> inverted;
    std::set_difference(all.begin(), all.end(), selection_.begin(), selection_.end(),
                        std::back_inserter(inverted));
    selection_ = std::move(inverted);
  }
  UpdateHighlight();
  calls_.Submit([session = *session_, action, brush] {
    CallResult r;
    absl::StatusOr<std::uint64_t> selected = session.Select(action, brush);
    r.status = selected.status();
    if (selected.ok()) r.message = absl::StrFormat("%d points selected", *selected);
    return r;
  });
}

void ViewerApp::QueueUndo(bool redo) {
  if (!session_.has_value()) return;
  calls_.Submit([session = *session_, redo] {
    CallResult r;
    absl::StatusOr<client::ToolResult> result = redo ? session.Redo() : session.Undo();
    r.status = result.status();
    if (result.ok()) {
      r.version = result->version;
      r.message = absl::StrFormat("%s: version %d", redo ? "redo" : "undo", result->version);
    }
    return r;
  });
}

absl::Status ViewerApp::DrainCalls() {
  absl::Status first = absl::OkStatus();
  for (CallResult& r : calls_.Take()) {
    expected_version_ = std::max(expected_version_, r.version);
    status_line_ = r.status.ok() ? r.message : r.status.ToString();
    if (first.ok()) first = r.status;
  }
  return first;
}

ToolForm* ViewerApp::FormOf(const std::string& tool) {
  for (ToolForm& f : forms_) {
    if (f.name() == tool) return &f;
  }
  return nullptr;
}

client::Scope ViewerApp::PanelScope() const {
  switch (panel_scope_) {
    case 1:
      return client::Scope::Selected();
    case 2:
      return client::Scope::InBrush(brush_);
    default:
      return client::Scope::All();
  }
}

absl::Status ViewerApp::StartTool(const std::string& tool,
                                  const client::SessionHandle::Params& params,
                                  const client::Scope& scope) {
  if (!session_.has_value()) {
    return absl::FailedPreconditionError("no session (connect or open first)");
  }
  if (run_ != nullptr) {
    return absl::FailedPreconditionError(absl::StrCat(run_->tool, " is still running"));
  }
  auto run = std::make_unique<ToolRun>();
  run->tool = tool;
  run->edits = std::make_unique<client::EditStream>(*session_, next_request_id_);
  absl::StatusOr<std::uint64_t> id = run->edits->Send(tool, params, scope);
  if (!id.ok()) return id.status();
  run->request_id = *id;
  next_request_id_ = *id + 1;
  run_ = std::move(run);
  status_line_ = absl::StrCat(tool, ": running");
  return absl::OkStatus();
}

std::optional<absl::Status> ViewerApp::PollTool() {
  if (run_ == nullptr) return std::nullopt;
  if (watch_ != nullptr) {
    if (std::optional<v1::ProgressEvent> p = watch_->progress(run_->request_id); p.has_value()) {
      run_->fraction = p->fraction();
      run_->stage = p->stage();
    }
  }
  if (run_->edits->answered() < run_->edits->sent() && !run_->edits->ended()) return std::nullopt;
  std::unique_ptr<ToolRun> run = std::move(run_);
  absl::StatusOr<std::vector<client::ToolResult>> results =
      run->edits->WaitAll(std::chrono::milliseconds(0));
  if (!results.ok()) {
    const absl::Status s = run->cancelled
                               ? absl::CancelledError(absl::StrCat(run->tool, ": cancelled"))
                               : results.status();
    status_line_ = s.ToString();
    return s;
  }
  const client::ToolResult& r = results->back();
  expected_version_ = std::max(expected_version_, r.version);
  status_line_ = absl::StrFormat("%s: -%d ~%d +%d, version %d, %.0f ms", run->tool, r.removed,
                                 r.changed, r.added, r.version, r.milliseconds);
  return absl::OkStatus();
}

absl::Status ViewerApp::WaitTool(std::string* report) {
  if (run_ == nullptr) return absl::FailedPreconditionError("no tool is running (run TOOL first)");
  const std::string tool = run_->tool;
  const auto deadline = std::chrono::steady_clock::now() + options_.wait_timeout;
  double fraction = 0.0;
  for (;;) {
    if (run_ != nullptr) fraction = std::max(fraction, run_->fraction);
    std::optional<absl::Status> done = PollTool();
    if (done.has_value()) {
      absl::StatusOr<v1::SessionInfo> info = session_->Info();
      if (!info.ok()) return info.status();
      *report =
          absl::StrFormat("{\"tool\":\"%s\",\"status\":\"%s\",\"progress\":%.3f,\"version\":%d}",
                          tool, absl::StatusCodeToString(done->code()), fraction, info->version());
      return absl::OkStatus();
    }
    if (std::chrono::steady_clock::now() > deadline) {
      return absl::DeadlineExceededError(absl::StrCat(tool, " did not finish in time"));
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
}

client::SessionHandle::Params ViewerApp::PreviewParams() {
  ToolForm* form = FormOf("outliers");
  client::SessionHandle::Params params =
      form != nullptr ? form->Params() : client::SessionHandle::Params{};
  params.erase("threshold");  // the cut is the slider's, applied here
  params.erase("percent");
  return params;
}

void ViewerApp::RequestPreview() {
  if (!session_.has_value()) return;
  preview_params_ = PreviewParams();
  preview_asked_ = true;
  preview_asked_version_ = shown_version_;
  // The cut goes along (it does not change the scores, which the server caches without it)
  // so that would_remove is the tool's count for it.
  client::SessionHandle::Params params = preview_params_;
  params[outlier_cut_.key()] = outlier_cut_.FormatValue();
  preview_calls_.Submit([session = *session_, params = std::move(params), scope = PanelScope(),
                         box = preview_box_] {
    CallResult r;
    absl::StatusOr<client::OutlierPreview> preview =
        session.ClassifyOutliers(params, scope, /*with_combined=*/true);
    r.status = preview.status();
    if (preview.ok()) {
      r.version = preview->version;
      r.message = absl::StrFormat("outliers: %d points scored%s in %.0f ms", preview->ids.size(),
                                  preview->cached ? " (cached)" : "", preview->milliseconds);
      std::lock_guard<std::mutex> lock(box->mu);
      box->fetched = *std::move(preview);
    }
    return r;
  });
}

bool ViewerApp::UpdatePreview(bool force) {
  bool fresh = false;
  {
    std::lock_guard<std::mutex> lock(preview_box_->mu);
    if (preview_box_->fetched.has_value()) {
      preview_ = std::move(preview_box_->fetched);
      preview_box_->fetched.reset();
      fresh = true;
    }
  }
  for (CallResult& r : preview_calls_.Take()) {
    status_line_ = r.status.ok() ? r.message : r.status.ToString();
  }
  if (!fresh && !force && preview_cut_.by_percent == outlier_cut_.by_percent &&
      preview_cut_.value == outlier_cut_.value) {
    return false;
  }
  preview_cut_ = outlier_cut_;
  preview_ids_ = preview_.has_value() && preview_on_ ? PreviewIds(*preview_, outlier_cut_)
                                                     : std::vector<PointId>{};
  UpdateHighlight();
  return true;
}

void ViewerApp::UpdateHighlight() { style_dirty_ = true; }

double ViewerApp::PickRadiusPx() const {
  return splats_->max_radius() * camera_.pixels_per_unit() + 1.0;
}

void ViewerApp::Pick(double x, double y, const DepthWindow& depth) {
  picked_.reset();
  picked_text_.clear();
  if (watch_ == nullptr) return;
  watch_->WithReplica([&](const client::Replica& r) {
    if (!r.ready()) return;
    std::optional<Slot> slot = PickPoint(r.points(), camera_, x, y, depth, PickRadiusPx());
    if (!slot.has_value()) return;
    picked_ = r.points().id(*slot);
    picked_text_ = DescribePoint(r.points(), *slot);
  });
}

void ViewerApp::SharePresence(bool force) {
  if (!session_.has_value() || presence_calls_.pending() > 0) return;
  for (CallResult& r : presence_calls_.Take()) {
    if (!r.status.ok() && r.status.code() != absl::StatusCode::kResourceExhausted) {
      status_line_ = r.status.ToString();
    }
  }
  const auto now = std::chrono::steady_clock::now();
  std::optional<Brush> brush;
  if (brush_mode_) brush = brush_;
  const bool moved = brush.has_value() != presence_brush_.has_value() ||
                     (brush.has_value() && !SameBrush(*brush, *presence_brush_));
  if (!force && now - presence_sent_ < kPresenceInterval) return;
  if (!force && !moved && presence_any_ && now - presence_sent_ < kPresenceHeartbeat) return;
  presence_sent_ = now;
  presence_brush_ = brush;
  presence_any_ = true;
  presence_calls_.Submit([session = *session_, label = presence_label_, brush] {
    CallResult r;
    absl::StatusOr<std::uint32_t> n =
        session.UpdatePresence(label, brush.has_value() ? &*brush : nullptr);
    r.status = n.status();
    if (n.ok()) r.message = absl::StrFormat("%d clients present", *n);
    return r;
  });
}

void ViewerApp::LeaveSession() {
  if (!session_.has_value() || !presence_any_) return;
  presence_calls_.WaitIdle(std::chrono::seconds(2));
  presence_calls_.Take();
  session_->UpdatePresence(presence_label_, nullptr, /*leave=*/true).IgnoreError();  // best effort
  presence_any_ = false;
}

std::vector<Brush> ViewerApp::OthersBrushes() const {
  std::vector<Brush> out;
  if (watch_ == nullptr) return out;
  for (const v1::ClientPresence& p : watch_->presence()) {
    if (p.client() == client_name_ || !p.has_brush()) continue;
    if (absl::StatusOr<Brush> b = wire::FromProto(p.brush(), "brush"); b.ok()) out.push_back(*b);
  }
  return out;
}

void ViewerApp::HandleInput() {
  ImGuiIO& io = ImGui::GetIO();
  double x = 0.0, y = 0.0;
  glfwGetCursorPos(window_, &x, &y);
  const auto report = [this](const absl::Status& s) {
    if (!s.ok()) status_line_ = s.ToString();
  };
  if (!io.WantCaptureMouse) {
    for (int button : {GLFW_MOUSE_BUTTON_LEFT, GLFW_MOUSE_BUTTON_RIGHT, GLFW_MOUSE_BUTTON_MIDDLE}) {
      if (drag_button_ < 0 && glfwGetMouseButton(window_, button) == GLFW_PRESS) {
        drag_button_ = button;
        drag_x_ = x;
        drag_y_ = y;
        drag_moved_ = false;
        // In brush mode a plain left drag strokes (Ctrl orbits, Shift pans).
        if (brush_mode_ && button == GLFW_MOUSE_BUTTON_LEFT && !io.KeyCtrl && !io.KeyShift &&
            session_.has_value()) {
          const std::string& action = stroke_actions_[static_cast<std::size_t>(stroke_action_)];
          const ToolForm* form = FormOf(action);
          report(BeginStroke(action,
                             form != nullptr ? form->Params() : client::SessionHandle::Params{}, x,
                             y, pointer_depth_));
        }
      }
    }
    if (io.MouseWheel != 0.0f) {
      if (brush_mode_ && io.KeyAlt) {
        brush_ = ResizeBrush(brush_, camera_, std::pow(1.1, io.MouseWheel), false, 1e-9, 1e9);
      } else if (io.KeyShift && camera_.perspective()) {
        // As MeshLab: Shift + wheel widens or narrows the field of view.
        perspective_fov_ = std::clamp(perspective_fov_ - 5.0 * io.MouseWheel, 5.0, 120.0);
        SetPerspective(true);
      } else {
        camera_.ZoomAt(x, y, std::pow(1.15, io.MouseWheel));
      }
    }
    if (io.MouseDoubleClicked[0] && !brush_mode_) FitCamera();
  }
  const bool stroking = stroke_ != nullptr && !stroke_->released;
  if (drag_button_ >= 0) {
    if (glfwGetMouseButton(window_, drag_button_) != GLFW_PRESS) {
      // A left click that did not move picks the point under it.
      if (drag_button_ == GLFW_MOUSE_BUTTON_LEFT && !drag_moved_ && !stroking && !brush_mode_) {
        pick_pending_ = Eigen::Vector2d(x, y);
      }
      drag_button_ = -1;
      if (stroking) stroke_->released = true;
    } else if (x != drag_x_ || y != drag_y_) {
      drag_moved_ = true;
      if (stroking) {
        report(ContinueStroke(x, y, pointer_depth_));
      } else {
        const bool pan =
            drag_button_ != GLFW_MOUSE_BUTTON_LEFT || io.KeyShift || (io.KeyCtrl && !brush_mode_);
        if (pan) {
          camera_.Pan(x - drag_x_, y - drag_y_);
        } else {
          camera_.Orbit(drag_x_, drag_y_, x, y);
        }
      }
      drag_x_ = x;
      drag_y_ = y;
    }
  } else if (brush_mode_ && !io.WantCaptureMouse) {
    MoveBrushTo(x, y, pointer_depth_);  // the brush hovers under the pointer
  }
  if (io.WantCaptureKeyboard) return;
  const auto pressed = [](int key) { return ImGui::IsKeyPressed(key, true); };
  if (io.KeyCtrl && pressed(GLFW_KEY_Z)) QueueUndo(io.KeyShift);
  if (io.KeyCtrl && pressed(GLFW_KEY_Y)) QueueUndo(true);
  if (io.KeyCtrl) return;
  if (ImGui::IsKeyPressed(GLFW_KEY_F, false)) FitCamera();
  if (ImGui::IsKeyPressed(GLFW_KEY_P, false)) SetPerspective(!camera_.perspective());
  if (ImGui::IsKeyPressed(GLFW_KEY_B, false)) brush_mode_ = !brush_mode_;
  if (!brush_mode_) return;
  EnsureBrush();
  constexpr double kTurn = std::numbers::pi / 12;  // 15 degrees a key press
  if (ImGui::IsKeyPressed(GLFW_KEY_S, false)) follow_surface_ = !follow_surface_;
  if (ImGui::IsKeyPressed(GLFW_KEY_TAB, false)) {
    brush_.shape = brush_.shape == BrushShape::kBox ? BrushShape::kEllipsoid : BrushShape::kBox;
  }
  if (ImGui::IsKeyPressed(GLFW_KEY_V, false)) brush_ = AlignToView(brush_, camera_);
  if (pressed(GLFW_KEY_RIGHT_BRACKET)) brush_ = ResizeBrush(brush_, camera_, 1.1, false, 1e-9, 1e9);
  if (pressed(GLFW_KEY_LEFT_BRACKET))
    brush_ = ResizeBrush(brush_, camera_, 1 / 1.1, false, 1e-9, 1e9);
  if (pressed(GLFW_KEY_PERIOD)) brush_ = ResizeBrush(brush_, camera_, 1.1, true, 1e-9, 1e9);
  if (pressed(GLFW_KEY_COMMA)) brush_ = ResizeBrush(brush_, camera_, 1 / 1.1, true, 1e-9, 1e9);
  if (pressed(GLFW_KEY_Q)) brush_ = RotateOnScreen(brush_, camera_, kTurn);
  if (pressed(GLFW_KEY_E)) brush_ = RotateOnScreen(brush_, camera_, -kTurn);
  if (pressed(GLFW_KEY_R)) brush_ = RotateOnScreen(brush_, camera_, kTurn, true);
  if (pressed(GLFW_KEY_T)) brush_ = RotateOnScreen(brush_, camera_, -kTurn, true);
  if (ImGui::IsKeyPressed(GLFW_KEY_DELETE, false) && session_.has_value()) {
    report(ApplyTool("erase", {}, client::Scope::Selected()));
  }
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
  PollStroke();
  PollTool();
  SharePresence(false);
  UpdatePreview(false);
  if (absl::Status s = DrainCalls(); !s.ok()) status_line_ = s.ToString();
  glViewport(0, 0, fw, fh);
  glClearColor(kBackground.r / 255.0f, kBackground.g / 255.0f, kBackground.b / 255.0f, 1.0f);
  glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT);
  splats_->Draw(camera_);
  if (brush_mode_) {
    // What the pointer sees, for the next frame's brush placement.
    double x = 0.0, y = 0.0;
    glfwGetCursorPos(window_, &x, &y);
    pointer_depth_ = DepthWindow::Around(x, y, PointerRadiusPx(), fw, fh);
    ReadDepth(fh, &pointer_depth_);
    const bool on = follow_surface_ && RobustDepth(pointer_depth_, x, y, PointerRadiusPx());
    overlay_->Draw(camera_, brush_, on ? kBrushColor : kBrushOffSurface);
  }
  if (pick_pending_.has_value()) {
    const Eigen::Vector2d at = *pick_pending_;
    pick_pending_.reset();
    DepthWindow window = DepthWindow::Around(at.x(), at.y(), 8.0, fw, fh);
    ReadDepth(fh, &window);
    Pick(at.x(), at.y(), window);
  }
  DrawMarkers();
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
