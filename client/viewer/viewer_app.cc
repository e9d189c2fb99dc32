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
#include "imgui.h"
#include "proto/wire/wire_codec.h"
#include "server/core/scores.h"

namespace scanclean::viewer {
namespace {

const Rgba kBackground{250, 250, 250, 255};  // as `scanclean render`
const Rgba kBrushColor{20, 110, 220, 255};
const Rgba kBrushOffSurface{150, 150, 150, 255};
const Rgba kOthersBrush{240, 140, 20, 255};
const Rgba kPickedMarker{150, 40, 200, 255};

// Presence updates at most this often (the server's own minimum is 50 ms), and this often
// while nothing moves, so that the others do not forget this viewer (their timeout is 30 s).
constexpr auto kPresenceInterval = std::chrono::milliseconds(60);
constexpr auto kPresenceHeartbeat = std::chrono::seconds(10);

bool SameBrush(const Brush& a, const Brush& b) {
  return a.shape == b.shape && a.center == b.center && a.half_extents == b.half_extents &&
         a.rotation.coeffs() == b.rotation.coeffs();
}

// The non-tool actions of a drag.
constexpr char kSelectAdd[] = "select-add";
constexpr char kSelectSubtract[] = "select-subtract";

std::string FormatPoint(const Eigen::Vector3d& p) {
  return absl::StrFormat("[%.9g,%.9g,%.9g]", p.x(), p.y(), p.z());
}

absl::Status NeedWords(const ScriptLine& line, std::size_t count, const char* usage) {
  if (line.words.size() != count) {
    return absl::InvalidArgumentError(absl::StrCat("expected '", usage, "'"));
  }
  return absl::OkStatus();
}

}  // namespace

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
  highlighted_.clear();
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
  std::uint64_t removed = 0, changed = 0, added = 0;
  for (const client::ToolResult& r : *results) {
    expected_version_ = std::max(expected_version_, r.version);
    removed += r.removed;
    changed += r.changed;
    added += r.added;
  }
  status_line_ = absl::StrFormat("%s: %d brushes, -%d ~%d +%d", stroke->action,
                                 stroke->centres.size(), removed, changed, added);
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

void ViewerApp::UpdateHighlight() {
  highlighted_.clear();
  std::set_union(selection_.begin(), selection_.end(), preview_ids_.begin(), preview_ids_.end(),
                 std::back_inserter(highlighted_));
  style_dirty_ = true;
}

void ViewerApp::DrawFields(ToolForm& form, const std::vector<std::string>& skip) {
  for (ToolForm::Field& f : form.fields()) {
    const v1::ToolParam& p = f.param;
    if (IsScopeParam(p) && p.type() != v1::PARAM_TYPE_BRUSH) continue;
    if (std::find(skip.begin(), skip.end(), p.name()) != skip.end()) continue;
    ImGui::PushID(p.name().c_str());
    const char* label = p.name().c_str();
    std::optional<std::string> set;
    switch (p.type()) {
      case v1::PARAM_TYPE_INT: {
        int v = static_cast<int>(std::lround(ToolForm::Number(f, 1.0)));
        const bool bounded = p.has_min() && p.has_max() && p.max() - p.min() <= 4096;
        if (bounded
                ? ImGui::SliderInt(label, &v, static_cast<int>(p.min()), static_cast<int>(p.max()))
                : ImGui::InputInt(label, &v)) {
          set = absl::StrCat(std::lround(ToolForm::Clamp(p, v, 1.0)));
        }
        break;
      }
      case v1::PARAM_TYPE_REAL: {
        double v = ToolForm::Number(f, 1e-6);
        const double lo = p.has_min() ? p.min() : 0.0, hi = p.has_max() ? p.max() : 0.0;
        const bool bounded = p.has_min() && p.has_max();
        if (bounded ? ImGui::SliderScalar(label, ImGuiDataType_Double, &v, &lo, &hi, "%.4g")
                    : ImGui::InputDouble(label, &v, 0.0, 0.0, "%.6g")) {
          set = absl::StrFormat("%.9g", ToolForm::Clamp(p, v, 1e-6));
        }
        break;
      }
      case v1::PARAM_TYPE_BOOL: {
        bool v = f.value == "1" || f.value == "true";
        if (ImGui::Checkbox(label, &v)) set.emplace(v ? "1" : "0");
        break;
      }
      case v1::PARAM_TYPE_CHOICE: {
        int current = 0;
        std::vector<const char*> names;
        for (int i = 0; i < p.choices_size(); ++i) {
          names.push_back(p.choices(i).c_str());
          if (p.choices(i) == f.value) current = i;
        }
        if (ImGui::Combo(label, &current, names.data(), static_cast<int>(names.size()))) {
          set = p.choices(current);
        }
        break;
      }
      case v1::PARAM_TYPE_VECTOR3: {
        double v[3] = {0.0, 0.0, 0.0};
        absl::StatusOr<Eigen::Vector3d> parsed = ParsePoint(f.value);
        if (parsed.ok()) {
          for (int i = 0; i < 3; ++i) v[i] = (*parsed)[i];
        }
        if (ImGui::InputScalarN(label, ImGuiDataType_Double, v, 3, nullptr, nullptr, "%.6g")) {
          set = absl::StrFormat("%.9g,%.9g,%.9g", v[0], v[1], v[2]);
        }
        break;
      }
      case v1::PARAM_TYPE_SEED: {
        std::uint64_t v = 0;
        if (!absl::SimpleAtoi(f.value, &v)) v = 0;
        if (ImGui::InputScalar(label, ImGuiDataType_U64, &v)) set = absl::StrCat(v);
        break;
      }
      case v1::PARAM_TYPE_BRUSH:
        if (!IsScopeParam(p) && ImGui::Button(absl::StrCat(p.name(), ": the brush").c_str())) {
          set = FormatBrush(brush_);
        }
        break;
      default:
        ImGui::TextDisabled("%s", label);
        break;
    }
    if (set.has_value()) form.Set(p.name(), *set).IgnoreError();  // a field of this form
    if (f.given) {
      ImGui::SameLine();
      if (ImGui::SmallButton("default")) form.Reset(p.name());
    } else if (p.auto_default()) {
      ImGui::SameLine();
      ImGui::TextDisabled("auto");
    }
    if (ImGui::IsItemHovered() || ImGui::IsItemActive()) {
      ImGui::SetTooltip("%s%s%s (default %s)", p.help().c_str(), p.unit().empty() ? "" : ", ",
                        p.unit().c_str(),
                        p.default_value().empty() ? "unset" : p.default_value().c_str());
    }
    ImGui::PopID();
  }
}

void ViewerApp::DrawRunning() {
  if (run_ == nullptr) return;
  const std::string label =
      run_->stage.empty() ? run_->tool : absl::StrCat(run_->tool, ": ", run_->stage);
  ImGui::ProgressBar(static_cast<float>(run_->fraction), ImVec2(-1, 0), label.c_str());
  if (!run_->cancelled && ImGui::Button("cancel")) {
    run_->cancelled = true;
    run_->edits->Cancel();
  }
}

void ViewerApp::DrawToolPanels() {
  if (open_panels_) ImGui::SetNextItemOpen(true);
  if (!ImGui::CollapsingHeader("tools")) return;
  ImGui::Combo("scope", &panel_scope_, "all\0selection\0brush\0");
  for (ToolForm& form : forms_) {
    if (form.name() == "outliers") continue;  // the outlier panel
    if (open_panels_) ImGui::SetNextItemOpen(true);
    if (!ImGui::TreeNode(form.name().c_str())) continue;
    ImGui::TextWrapped("%s", form.summary().c_str());
    DrawFields(form, {});
    if (run_ == nullptr && ImGui::Button("apply")) {
      if (absl::Status s = StartTool(form.name(), form.Params(), PanelScope()); !s.ok()) {
        status_line_ = s.ToString();
      }
    }
    ImGui::TreePop();
  }
}

void ViewerApp::DrawOutlierPanel() {
  ToolForm* form = FormOf("outliers");
  if (form == nullptr) return;
  if (open_panels_) ImGui::SetNextItemOpen(true);
  if (!ImGui::CollapsingHeader("outliers")) return;
  if (ImGui::Checkbox("preview", &preview_on_)) {
    if (preview_on_) RequestPreview();
    UpdatePreview(true);
  }
  DrawFields(*form, {"threshold", "percent"});
  int by = outlier_cut_.by_percent ? 1 : 0;
  if (ImGui::RadioButton("threshold", &by, 0) || ImGui::RadioButton("percent", &by, 1)) {
    outlier_cut_.by_percent = by == 1;
    outlier_cut_.value = outlier_cut_.by_percent ? 1.0 : SnapThreshold(OutlierCut{}.value);
  }
  double v = outlier_cut_.value;
  const double lo = 0.0, hi = outlier_cut_.by_percent ? 100.0 : 1.0;
  if (ImGui::SliderScalar("cut", ImGuiDataType_Double, &v, &lo, &hi, "%.4f")) {
    outlier_cut_.value = outlier_cut_.by_percent ? v : SnapThreshold(v);
  }
  if (preview_on_) {
    // Scores again when the criteria's parameters or the session changed (cheap while the
    // server's cache holds them); the cut alone only recomputes the red points here.
    if (preview_calls_.pending() == 0 &&
        (PreviewParams() != preview_params_ || preview_asked_version_ < shown_version_)) {
      RequestPreview();
    }
    if (preview_.has_value()) {
      ImGui::Text("%zu of %zu points red", preview_ids_.size(), preview_->ids.size());
    } else {
      ImGui::TextDisabled("scoring...");
    }
  }
  if (run_ == nullptr && ImGui::Button("remove the red points")) {
    client::SessionHandle::Params params = PreviewParams();
    params[outlier_cut_.key()] = outlier_cut_.FormatValue();
    if (absl::Status s = StartTool("outliers", params, PanelScope()); !s.ok()) {
      status_line_ = s.ToString();
    }
  }
}

void ViewerApp::DrawMarkers() {
  if (picked_.has_value() && watch_ != nullptr) {
    // A small box around the picked point, 4 pixels either side.
    watch_->WithReplica([&](const client::Replica& r) {
      const Slot s = r.points().SlotOf(*picked_);
      if (s == kNoSlot) return;
      Brush marker;
      marker.center = r.points().ToWorld(r.points().positions()[s]);
      marker.half_extents = Eigen::Vector3d::Constant(4.0 / camera_.pixels_per_unit());
      overlay_->Draw(camera_, AlignToView(marker, camera_), kPickedMarker);
    });
  }
  for (const Brush& b : OthersBrushes()) overlay_->Draw(camera_, b, kOthersBrush);
}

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

void ViewerApp::DrawPresencePanel() {
  if (watch_ == nullptr) return;
  const std::vector<v1::ClientPresence> present = watch_->presence();
  if (open_panels_) ImGui::SetNextItemOpen(true);
  if (!ImGui::CollapsingHeader(absl::StrFormat("present (%d)###present", present.size()).c_str())) {
    return;
  }
  ImGui::Text("you are %s", presence_label_.c_str());
  for (const v1::ClientPresence& p : present) {
    const bool me = p.client() == client_name_;
    ImGui::BulletText("%s%s%s", p.label().c_str(), me ? " (you)" : "",
                      p.has_brush() ? ", brushing" : "");
  }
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
    brush_given_ = true;
    return absl::OkStatus();
  }
  if (verb == "follow") {
    if (w.size() != 2 || (w[1] != "surface" && w[1] != "free")) {
      return absl::InvalidArgumentError("expected 'follow surface|free'");
    }
    follow_surface_ = w[1] == "surface";
    return absl::OkStatus();
  }
  if (verb == "pointer") {
    if (absl::Status s = NeedWords(line, 2, "pointer X,Y"); !s.ok()) return s;
    absl::StatusOr<Eigen::Vector2d> px = ParsePixel(w[1]);
    if (!px.ok()) return px.status();
    if (absl::Status s = Sync(); !s.ok()) return s;
    absl::StatusOr<DepthWindow> depth = PointerDepth(px->x(), px->y());
    if (!depth.ok()) return depth.status();
    const Placement p = MoveBrushTo(px->x(), px->y(), *depth);
    absl::PrintF("{\"pointer\":[%g,%g],\"center\":%s,\"on_surface\":%s}\n", px->x(), px->y(),
                 FormatPoint(p.center), p.on_surface ? "true" : "false");
    return absl::OkStatus();
  }
  if (verb == "drag") {
    absl::StatusOr<DragSpec> drag = ParseDrag(w);
    if (!drag.ok()) return drag.status();
    if (absl::Status s = Sync(); !s.ok()) return s;
    // The pointer's depth comes from the picture as it was when the button went down: the
    // script does not wait for answers in between (on screen, the picture follows them).
    for (int i = 0; i < drag->steps; ++i) {
      const Eigen::Vector2d px = drag->Pointer(i);
      absl::StatusOr<DepthWindow> depth = PointerDepth(px.x(), px.y());
      if (!depth.ok()) return depth.status();
      absl::Status s = i == 0 ? BeginStroke(drag->action, drag->params, px.x(), px.y(), *depth)
                              : ContinueStroke(px.x(), px.y(), *depth);
      if (!s.ok()) return s;
    }
    const std::vector<Eigen::Vector3d> centres = stroke_->centres;
    stroke_->released = true;
    if (absl::Status s = FinishStroke(); !s.ok()) return s;
    if (absl::Status s = Sync(); !s.ok()) return s;
    std::vector<std::string> out;
    for (const Eigen::Vector3d& c : centres) out.push_back(FormatPoint(c));
    absl::PrintF("{\"drag\":\"%s\",\"brush\":\"%s\",\"centers\":[%s]}\n", drag->action,
                 FormatBrush(brush_), absl::StrJoin(out, ","));
    return absl::OkStatus();
  }
  if (verb == "select") {
    static const std::map<std::string, client::SelectAction> kActions = {
        {"add", client::SelectAction::kAdd},
        {"subtract", client::SelectAction::kSubtract},
        {"clear", client::SelectAction::kClear},
        {"invert", client::SelectAction::kInvert}};
    auto it = w.size() == 2 ? kActions.find(w[1]) : kActions.end();
    if (it == kActions.end()) {
      return absl::InvalidArgumentError("expected 'select add|subtract|clear|invert'");
    }
    if (absl::Status s = Sync(); !s.ok()) return s;
    EnsureBrush();
    QueueSelect(it->second, brush_);
    if (absl::Status s = Sync(); !s.ok()) return s;
    absl::PrintF("{\"select\":\"%s\",\"shown\":%d,\"server\":\"%s\"}\n", w[1], selection_.size(),
                 status_line_);
    return absl::OkStatus();
  }
  if (verb == "slider") {
    if (w.size() < 3 || w[1] != "outliers") {
      return absl::InvalidArgumentError(
          "expected 'slider outliers percent=P|threshold=T [key=value...]'");
    }
    absl::StatusOr<std::map<std::string, std::string>> params = ParseParams(w, 2);
    if (!params.ok()) return params.status();
    ToolForm* form = FormOf("outliers");
    if (form == nullptr) return absl::FailedPreconditionError("the server has no outliers tool");
    OutlierCut cut;
    int cuts = 0;
    for (const auto& [key, value] : *params) {
      if (key == "percent" || key == "threshold") {
        double v = 0.0;
        if (!absl::SimpleAtod(value, &v) || !(v >= 0.0) || v > (key == "percent" ? 100.0 : 1.0)) {
          return absl::InvalidArgumentError(absl::StrCat(
              key, "=", value, ": expected a number in [0, ", key == "percent" ? "100" : "1", "]"));
        }
        cut.by_percent = key == "percent";
        cut.value = cut.by_percent ? v : SnapThreshold(v);
        ++cuts;
      } else if (absl::Status s = form->Set(key, value); !s.ok()) {
        return s;
      }
    }
    if (cuts != 1) return absl::InvalidArgumentError("expected one of percent=P or threshold=T");
    if (absl::Status s = Sync(); !s.ok()) return s;
    outlier_cut_ = cut;
    preview_on_ = true;
    RequestPreview();
    if (!preview_calls_.WaitIdle(options_.wait_timeout)) {
      return absl::DeadlineExceededError("the outlier scores did not come in time");
    }
    UpdatePreview(true);
    if (!preview_.has_value()) return absl::UnavailableError(status_line_);
    if (absl::Status s = Refresh(false); !s.ok()) return s;
    std::vector<std::string> ids;
    for (PointId id : preview_ids_) ids.push_back(absl::StrCat(id));
    absl::PrintF(
        "{\"slider\":\"outliers\",\"%s\":%s,\"version\":%d,\"scored\":%d,"
        "\"would_remove\":%d,\"ids\":[%s]}\n",
        cut.key(), cut.FormatValue(), preview_->version, preview_->ids.size(),
        preview_->would_remove, absl::StrJoin(ids, ","));
    return absl::OkStatus();
  }
  if (verb == "run") {
    if (w.size() < 2) return absl::InvalidArgumentError("expected 'run TOOL [key=value...]'");
    absl::StatusOr<std::map<std::string, std::string>> params = ParseParams(w, 2);
    if (!params.ok()) return params.status();
    // The watch must be live first: its progress events are what the run reports, and a
    // snapshot asked for while a long tool runs may wait for it.
    if (absl::Status s = Sync(); !s.ok()) return s;
    return StartTool(w[1], *params, client::Scope{});
  }
  if (verb == "wait-progress") {
    if (absl::Status s = NeedWords(line, 1, "wait-progress"); !s.ok()) return s;
    const auto deadline = std::chrono::steady_clock::now() + options_.wait_timeout;
    while (run_ != nullptr && run_->fraction <= 0.0) {
      if (std::optional<absl::Status> done = PollTool(); done.has_value()) {
        return absl::FailedPreconditionError("the tool finished before reporting progress");
      }
      if (std::chrono::steady_clock::now() > deadline) {
        return absl::DeadlineExceededError("no progress reported in time");
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    if (run_ == nullptr) return absl::FailedPreconditionError("no tool is running");
    absl::PrintF("{\"progress\":%.3f,\"stage\":\"%s\"}\n", run_->fraction, run_->stage);
    return absl::OkStatus();
  }
  if (verb == "cancel") {
    if (absl::Status s = NeedWords(line, 1, "cancel"); !s.ok()) return s;
    if (run_ == nullptr) return absl::FailedPreconditionError("no tool is running");
    run_->cancelled = true;
    run_->edits->Cancel();
    return absl::OkStatus();
  }
  if (verb == "wait-tool") {
    if (absl::Status s = NeedWords(line, 1, "wait-tool"); !s.ok()) return s;
    std::string report;
    if (absl::Status s = WaitTool(&report); !s.ok()) return s;
    absl::PrintF("%s\n", report);
    return absl::OkStatus();
  }
  if (verb == "latency") {
    // A stroke sent one request at a time: each time from the send until this viewer has the
    // answer's version uploaded and drawn (glFinish), on a clock other processes share.
    std::vector<std::string> words = w;
    words[0] = "stroke";
    absl::StatusOr<StrokeSpec> stroke = ParseStroke(words);
    if (!stroke.ok()) return stroke.status();
    if (absl::Status s = Sync(); !s.ok()) return s;
    client::EditStream edits(*session_, next_request_id_);
    std::vector<double> ms;
    for (int i = 0; i < stroke->steps; ++i) {
      Brush b = brush_;
      b.center = stroke->Center(i);
      const auto sent = std::chrono::steady_clock::now();
      absl::StatusOr<std::uint64_t> id =
          edits.Send(stroke->tool, stroke->params, client::Scope::InBrush(b));
      if (!id.ok()) return id.status();
      next_request_id_ = *id + 1;
      const auto deadline = sent + options_.wait_timeout;
      for (;;) {
        bool shown = false;
        if (edits.answered() > static_cast<std::uint64_t>(i)) {
          expected_version_ = std::max(expected_version_, edits.latest_version());
          watch_->WithReplica([&](const client::Replica& r) {
            shown = r.ready() && r.version() >= expected_version_;
          });
        }
        if (shown) break;
        if (edits.ended() || std::chrono::steady_clock::now() > deadline) {
          return absl::DeadlineExceededError(absl::StrCat("latency: step ", i, " not shown"));
        }
        std::this_thread::sleep_for(std::chrono::microseconds(200));
      }
      if (absl::Status s = Refresh(false); !s.ok()) return s;
      if (absl::StatusOr<std::vector<double>> f = splats_->TimeFrames(camera_, kBackground, 1);
          !f.ok()) {
        return f.status();
      }
      const auto shown = std::chrono::steady_clock::now();
      ms.push_back(std::chrono::duration<double, std::milli>(shown - sent).count());
      absl::PrintF(
          "{\"version\":%d,\"sent_ns\":%d,\"own_ms\":%.3f}\n", expected_version_,
          std::chrono::duration_cast<std::chrono::nanoseconds>(sent.time_since_epoch()).count(),
          ms.back());
    }
    if (absl::StatusOr<std::vector<client::ToolResult>> r = edits.WaitAll(options_.wait_timeout);
        !r.ok()) {
      return r.status();
    }
    std::sort(ms.begin(), ms.end());
    absl::PrintF(
        "{\"latency\":\"own\",\"steps\":%d,\"median_ms\":%.3f,\"p99_ms\":%.3f,"
        "\"max_ms\":%.3f}\n",
        ms.size(), ms[ms.size() / 2],
        ms[std::min(ms.size() - 1, static_cast<std::size_t>(0.99 * ms.size()))], ms.back());
    return absl::OkStatus();
  }
  if (verb == "watch-latency") {
    // Draws each version as it arrives and prints when it was on screen, for `latency` in
    // another viewer to compare with its send times.
    int versions = 0;
    if (w.size() != 2 || !absl::SimpleAtoi(w[1], &versions) || versions < 1) {
      return absl::InvalidArgumentError("expected 'watch-latency N' with N >= 1");
    }
    if (absl::Status s = Sync(); !s.ok()) return s;
    std::uint64_t seen = shown_version_;
    const std::uint64_t last = seen + static_cast<std::uint64_t>(versions);
    absl::PrintF("{\"watching\":%d}\n", seen);
    std::fflush(stdout);
    const auto deadline = std::chrono::steady_clock::now() + options_.wait_timeout;
    while (seen < last) {
      std::uint64_t version = 0;
      watch_->WithReplica([&](const client::Replica& r) { version = r.ready() ? r.version() : 0; });
      if (version > seen) {
        if (absl::Status s = Refresh(false); !s.ok()) return s;
        if (absl::StatusOr<std::vector<double>> f = splats_->TimeFrames(camera_, kBackground, 1);
            !f.ok()) {
          return f.status();
        }
        const auto now = std::chrono::steady_clock::now().time_since_epoch();
        for (std::uint64_t v = seen + 1; v <= std::min(shown_version_, last); ++v) {
          absl::PrintF("{\"version\":%d,\"shown_ns\":%d}\n", v,
                       std::chrono::duration_cast<std::chrono::nanoseconds>(now).count());
        }
        seen = std::max(seen, shown_version_);
        continue;
      }
      if (watch_->ended() || std::chrono::steady_clock::now() > deadline) {
        return absl::DeadlineExceededError(absl::StrCat("watch-latency: at version ", seen));
      }
      std::this_thread::sleep_for(std::chrono::microseconds(200));
    }
    return absl::OkStatus();
  }
  if (verb == "pick") {
    if (absl::Status s = NeedWords(line, 2, "pick X,Y"); !s.ok()) return s;
    absl::StatusOr<Eigen::Vector2d> px = ParsePixel(w[1]);
    if (!px.ok()) return px.status();
    if (absl::Status s = Sync(); !s.ok()) return s;
    DepthWindow window =
        DepthWindow::Around(px->x(), px->y(), 8.0, camera_.width(), camera_.height());
    if (absl::Status s = splats_->CaptureDepth(camera_, &window); !s.ok()) return s;
    Pick(px->x(), px->y(), window);
    absl::PrintF("{\"pick\":[%g,%g],\"point\":%s}\n", px->x(), px->y(),
                 picked_.has_value() ? picked_text_ : "null");
    return absl::OkStatus();
  }
  if (verb == "presence") {
    if (absl::Status s = NeedWords(line, 2, "presence LABEL"); !s.ok()) return s;
    if (!session_.has_value()) {
      return absl::FailedPreconditionError("no session (connect or open first)");
    }
    presence_label_ = w[1];
    presence_calls_.WaitIdle(options_.wait_timeout);
    presence_calls_.Take();
    EnsureBrush();
    // With the current brush; a refusal for coming too soon after the last update waits.
    absl::StatusOr<std::uint32_t> n = session_->UpdatePresence(presence_label_, &brush_);
    if (n.status().code() == absl::StatusCode::kResourceExhausted) {
      std::this_thread::sleep_for(kPresenceInterval);
      n = session_->UpdatePresence(presence_label_, &brush_);
    }
    if (!n.ok()) return n.status();
    presence_any_ = true;
    presence_sent_ = std::chrono::steady_clock::now();
    presence_brush_ = brush_;
    absl::PrintF("{\"presence\":\"%s\",\"clients\":%d}\n", presence_label_, *n);
    return absl::OkStatus();
  }
  if (verb == "wait-presence") {
    int others = 0;
    if (w.size() < 2 || w.size() > 3 || !absl::SimpleAtoi(w[1], &others) || others < 0) {
      return absl::InvalidArgumentError("expected 'wait-presence N [LABEL]' with N >= 0");
    }
    if (watch_ == nullptr) return absl::FailedPreconditionError("no session");
    const auto deadline = std::chrono::steady_clock::now() + options_.wait_timeout;
    for (;;) {
      std::vector<std::string> labels;
      bool labelled = w.size() < 3;
      for (const v1::ClientPresence& p : watch_->presence()) {
        if (p.client() == client_name_) continue;
        labels.push_back(absl::StrCat("\"", p.label(), "\""));
        labelled = labelled || p.label() == w[2];
      }
      if (static_cast<int>(labels.size()) == others && labelled) {
        absl::PrintF("{\"present\":[%s],\"brushes\":%d}\n", absl::StrJoin(labels, ","),
                     OthersBrushes().size());
        return absl::OkStatus();
      }
      if (std::chrono::steady_clock::now() > deadline) {
        return absl::DeadlineExceededError(
            absl::StrCat(labels.size(), " other clients present, waited for ", others));
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
  }
  if (verb == "undo" || verb == "redo") {
    if (absl::Status s = NeedWords(line, 1, verb == "undo" ? "undo" : "redo"); !s.ok()) return s;
    QueueUndo(verb == "redo");
    return Sync();
  }
  if (verb == "stroke") {
    absl::StatusOr<StrokeSpec> stroke = ParseStroke(w);
    if (!stroke.ok()) return stroke.status();
    if (!session_.has_value()) {
      return absl::FailedPreconditionError("no session (connect or open first)");
    }
    // One request per step over one Edit stream, written without waiting for the answers.
    client::EditStream edits(*session_, next_request_id_);
    next_request_id_ += static_cast<std::uint64_t>(stroke->steps);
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
    const bool with_brush = w.size() == 3 && w[2] == "brush";
    if (w.size() != 2 && !with_brush) {
      return absl::InvalidArgumentError("expected 'screenshot FILE.png [brush]'");
    }
    if (absl::Status s = Sync(); !s.ok()) return s;
    std::function<void()> overlay;
    if (with_brush) {
      EnsureBrush();
      overlay = [this] {
        DrawMarkers();
        overlay_->Draw(camera_, brush_, kBrushColor);
      };
    }
    absl::StatusOr<render::Image> image = splats_->Capture(camera_, kBackground, overlay);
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
  if (verb == "ui-frames") {
    int frames = 0;
    if (w.size() != 2 || !absl::SimpleAtoi(w[1], &frames) || frames < 1 || frames > 10000) {
      return absl::InvalidArgumentError("expected 'ui-frames N' with N in [1, 10000]");
    }
    if (absl::Status s = Sync(); !s.ok()) return s;
    // The interactive loop itself, every panel open and the brush under the pointer.
    open_panels_ = true;
    brush_mode_ = true;
    const Camera camera = camera_;  // the window's size is not the screenshots'
    double sum = 0.0;
    for (int i = 0; i < frames; ++i) {
      Frame();
      sum += frame_ms_;
    }
    open_panels_ = false;
    brush_mode_ = false;
    camera_ = camera;
    absl::PrintF("{\"ui_frames\":%d,\"mean_ms\":%.2f,\"status\":\"%s\"}\n", frames, sum / frames,
                 status_line_);
    return absl::OkStatus();
  }
  if (verb == "quit") {
    *quit = true;
    return absl::OkStatus();
  }
  return absl::InvalidArgumentError(absl::StrCat(
      "unknown action '", verb,
      "' (connect, open, size, view, up, color, budget, brush, follow, pointer, stroke, drag, "
      "select, undo, redo, tool, run, wait-progress, cancel, wait-tool, slider, wait-version, "
      "presence, wait-presence, pick, latency, watch-latency, screenshot, frames, ui-frames, "
      "quit)"));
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
  if (picked_.has_value()) {
    ImGui::TextWrapped("picked: %s", picked_text_.c_str());
    if (ImGui::SmallButton("forget")) picked_.reset();
  } else {
    ImGui::TextDisabled("click a point to see what it holds");
  }
  DrawBrushPanel();
  DrawPresencePanel();
  DrawOutlierPanel();
  DrawToolPanels();
  DrawRunning();
  if (!status_line_.empty()) ImGui::TextWrapped("%s", status_line_.c_str());
  ImGui::TextDisabled("left: orbit, right/middle: pan, wheel: zoom");
  ImGui::End();
}

void ViewerApp::DrawBrushPanel() {
  if (open_panels_) ImGui::SetNextItemOpen(true);
  if (!ImGui::CollapsingHeader("brush", ImGuiTreeNodeFlags_DefaultOpen)) return;
  ImGui::Checkbox("brush mode (B)", &brush_mode_);
  ImGui::SameLine();
  ImGui::Checkbox("on surface (S)", &follow_surface_);
  EnsureBrush();
  int shape = brush_.shape == BrushShape::kBox ? 0 : 1;
  if (ImGui::Combo("shape (Tab)", &shape, "box\0ellipsoid\0")) {
    brush_.shape = shape == 0 ? BrushShape::kBox : BrushShape::kEllipsoid;
  }
  float extents[3] = {static_cast<float>(brush_.half_extents.x()),
                      static_cast<float>(brush_.half_extents.y()),
                      static_cast<float>(brush_.half_extents.z())};
  const float largest = std::max({extents[0], extents[1], extents[2]});
  if (ImGui::DragFloat3("half extents", extents, 0.01f * largest, 1e-9f, 1e9f, "%.4g")) {
    for (int i = 0; i < 3; ++i) brush_.half_extents[i] = std::max(1e-9, double{extents[i]});
  }
  if (ImGui::Button("face the view (V)")) brush_ = AlignToView(brush_, camera_);
  if (!stroke_actions_.empty()) {
    std::vector<const char*> names;
    for (const std::string& a : stroke_actions_) names.push_back(a.c_str());
    ImGui::Combo("drag does", &stroke_action_, names.data(), static_cast<int>(names.size()));
    ImGui::TextDisabled("(with the parameters of its tool panel)");
  }
  ImGui::Text("selection: %zu points", selection_.size());
  if (ImGui::Button("add")) QueueSelect(client::SelectAction::kAdd, brush_);
  ImGui::SameLine();
  if (ImGui::Button("subtract")) QueueSelect(client::SelectAction::kSubtract, brush_);
  ImGui::SameLine();
  if (ImGui::Button("clear")) QueueSelect(client::SelectAction::kClear, brush_);
  ImGui::SameLine();
  if (ImGui::Button("invert")) QueueSelect(client::SelectAction::kInvert, brush_);
  if (ImGui::Button("erase selection (Del)") && session_.has_value()) {
    if (absl::Status s = ApplyTool("erase", {}, client::Scope::Selected()); !s.ok()) {
      status_line_ = s.ToString();
    }
  }
  if (ImGui::Button("undo (Ctrl+Z)")) QueueUndo(false);
  ImGui::SameLine();
  if (ImGui::Button("redo (Ctrl+Y)")) QueueUndo(true);
  ImGui::TextDisabled("brush mode: left drag applies, Ctrl+left orbits, Alt+wheel or [ ] size,");
  ImGui::TextDisabled(", . depth, Q E turn, R T tilt");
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
