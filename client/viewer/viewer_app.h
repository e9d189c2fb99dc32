// The viewer application: a window (or a hidden one, for scripts), a session on a server, a
// Replica kept current by a Watch stream on its own thread, and the splat view of it.
#ifndef SCANCLEAN_CLIENT_VIEWER_VIEWER_APP_H_
#define SCANCLEAN_CLIENT_VIEWER_VIEWER_APP_H_

#include <GLFW/glfw3.h>

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "client/lib/edit_stream.h"
#include "client/lib/session_handle.h"
#include "client/render/splat_renderer.h"
#include "client/viewer/brush_control.h"
#include "client/viewer/brush_overlay.h"
#include "client/viewer/call_queue.h"
#include "client/viewer/camera.h"
#include "client/viewer/local_server.h"
#include "client/viewer/outlier_cut.h"
#include "client/viewer/picking.h"
#include "client/viewer/script.h"
#include "client/viewer/splat_view.h"
#include "client/viewer/tool_form.h"
#include "client/viewer/viewer_look.h"
#include "server/core/brush.h"

namespace scanclean::viewer {

struct ViewerOptions {
  int width = 1280;
  int height = 720;
  bool hidden = false;         // no visible window (script mode)
  std::string server_binary;   // for files opened without a server
  std::string view = "front";  // initial view, as `scanclean render --view`
  std::string up = "z";
  std::string color = "auto";
  std::size_t point_budget = 1'000'000;
  std::chrono::milliseconds wait_timeout{120'000};  // wait-version and screenshot
};

class ViewerApp {
 public:
  ViewerApp() = default;
  ~ViewerApp();
  ViewerApp(const ViewerApp&) = delete;
  ViewerApp& operator=(const ViewerApp&) = delete;

  // Creates the window, the OpenGL 3.3 core context and the UI.
  absl::Status Init(const ViewerOptions& options);
  // Joins `session` on the server at `target` ("host:port").
  absl::Status Connect(const std::string& target, const std::string& session);
  // Uploads `path` as a new session, to the connected server or to a private one started
  // for the purpose.
  absl::Status Open(const std::string& path);
  // Until the window closes or `stop` says so. Returns the process exit code.
  int RunInteractive(const std::function<bool()>& stop);
  // Runs every line in order; the first failure is printed as "script line N: ..." and
  // yields exit code 1.
  int RunScript(const std::vector<ScriptLine>& lines);

 private:
  absl::Status Execute(const ScriptLine& line, bool* quit);
  // The script actions (script_actions.cc), one per verb of Execute's table.
  absl::Status ActionConnect(const ScriptLine& line, bool* quit);
  absl::Status ActionOpen(const ScriptLine& line, bool* quit);
  absl::Status ActionSize(const ScriptLine& line, bool* quit);
  absl::Status ActionView(const ScriptLine& line, bool* quit);
  absl::Status ActionUp(const ScriptLine& line, bool* quit);
  absl::Status ActionProjection(const ScriptLine& line, bool* quit);
  absl::Status ActionScope(const ScriptLine& line, bool* quit);
  absl::Status ActionColor(const ScriptLine& line, bool* quit);
  absl::Status ActionBudget(const ScriptLine& line, bool* quit);
  absl::Status ActionBrush(const ScriptLine& line, bool* quit);
  absl::Status ActionFollow(const ScriptLine& line, bool* quit);
  absl::Status ActionPointer(const ScriptLine& line, bool* quit);
  absl::Status ActionDrag(const ScriptLine& line, bool* quit);
  absl::Status ActionSelect(const ScriptLine& line, bool* quit);
  absl::Status ActionSlider(const ScriptLine& line, bool* quit);
  absl::Status ActionRun(const ScriptLine& line, bool* quit);
  absl::Status ActionWaitProgress(const ScriptLine& line, bool* quit);
  absl::Status ActionCancel(const ScriptLine& line, bool* quit);
  absl::Status ActionWaitTool(const ScriptLine& line, bool* quit);
  absl::Status ActionLatency(const ScriptLine& line, bool* quit);
  absl::Status ActionWatchLatency(const ScriptLine& line, bool* quit);
  absl::Status ActionPick(const ScriptLine& line, bool* quit);
  absl::Status ActionPresence(const ScriptLine& line, bool* quit);
  absl::Status ActionWaitPresence(const ScriptLine& line, bool* quit);
  absl::Status ActionUndoOrRedo(const ScriptLine& line, bool* quit);
  absl::Status ActionStroke(const ScriptLine& line, bool* quit);
  absl::Status ActionTool(const ScriptLine& line, bool* quit);
  absl::Status ActionWaitVersion(const ScriptLine& line, bool* quit);
  absl::Status ActionScreenshot(const ScriptLine& line, bool* quit);
  absl::Status ActionFrames(const ScriptLine& line, bool* quit);
  absl::Status ActionUiFrames(const ScriptLine& line, bool* quit);
  absl::Status ActionQuit(const ScriptLine& line, bool* quit);
  // Waits until the replica has caught up with every version this viewer caused or was told
  // of, then uploads it if it changed.
  absl::Status Sync();
  // Uploads the replica when its version (or the style) changed; never waits.
  absl::Status Refresh(bool force);
  absl::Status ApplyTool(const std::string& tool, const client::SessionHandle::Params& params,
                         const client::Scope& scope);
  // After a new session was joined or opened.
  absl::Status Joined();

  // The brush (paper §5.1). A drag's action is a tool (its requests, scoped to the brush,
  // streamed over one Edit stream) or a selection change (`select-add`, `select-subtract`,
  // queued Select calls); both send at the centres StrokeSampler picks.
  struct Stroke {
    std::string action;
    client::SessionHandle::Params params;
    StrokeSampler sampler{1.0};
    std::unique_ptr<client::EditStream> edits;
    std::vector<Eigen::Vector3d> centres;  // sent so far
    bool released = false;
  };
  // The pointer's depth window's radius: the brush's smallest half extent on screen.
  double PointerRadiusPx() const;
  // A brush sized to the points (3 % of their diagonal) when none was given yet.
  void EnsureBrush();
  // Moves the brush under pixel (x, y) (on the surface when following it).
  Placement MoveBrushTo(double x, double y, const DepthWindow& depth);
  absl::Status BeginStroke(const std::string& action, const client::SessionHandle::Params& params,
                           double x, double y, const DepthWindow& depth);
  absl::Status ContinueStroke(double x, double y, const DepthWindow& depth);
  absl::Status SendAt(const std::vector<Eigen::Vector3d>& centres);
  // Per frame: takes the answers of the current stroke and closes it once released and
  // answered.
  void PollStroke();
  // The script's end of a drag: until every request is answered.
  absl::Status FinishStroke();
  // Queues a selection change with `brush` and mirrors it on the replica's points.
  void QueueSelect(client::SelectAction action, const Brush& brush);
  void QueueUndo(bool redo);
  // Takes the results of finished calls (versions, status line, first error).
  absl::Status DrainCalls();
  // The pixels under the brush's window around the pointer at (x, y) (script: offscreen).
  absl::StatusOr<DepthWindow> PointerDepth(double x, double y);

  // The tool panels: one ToolForm per ListTools entry, a tool run at a time over its own Edit
  // stream (progress from the watch, cancel by cancelling the stream).
  ToolForm* FormOf(const std::string& tool);
  client::Scope PanelScope() const;
  absl::Status StartTool(const std::string& tool, const client::SessionHandle::Params& params,
                         const client::Scope& scope);
  // Per frame: when the running tool has finished, its status (and the run is closed).
  std::optional<absl::Status> PollTool();
  // The script's wait for the running tool.
  absl::Status WaitTool(std::string* report);
  void DrawToolPanels();
  void DrawFields(ToolForm& form, const std::vector<std::string>& skip);
  void DrawRunning();

  // The outlier panel (paper §5.3.4, Fig. 5): scores fetched with ClassifyOutliers on a
  // worker thread whenever the criteria's parameters or the session changed; the slider's
  // cut is applied here, so the red preview follows it without a call.
  client::SessionHandle::Params PreviewParams();
  void RequestPreview();
  // Takes a fetched preview and recomputes the cut's ids; true when they changed.
  bool UpdatePreview(bool force);
  void UpdateHighlight();
  void DrawOutlierPanel();

  // Presence: this viewer's label and brush told to the session (at most every
  // kPresenceInterval, and every kPresenceHeartbeat while nothing moves), the others' brushes
  // drawn where they are.
  void SharePresence(bool force);
  void LeaveSession();
  // The other clients' brushes, in world coordinates.
  std::vector<Brush> OthersBrushes() const;
  void DrawPresencePanel();

  // Picking: the point drawn under pixel (x, y) of `depth`'s image; its description is shown.
  void Pick(double x, double y, const DepthWindow& depth);
  double PickRadiusPx() const;
  // The picked point's marker and the others' brushes, over the splats.
  void DrawMarkers();
  Eigen::AlignedBox3d ReplicaBounds() const;
  void FitCamera();
  // Perspective at perspective_fov_ (P, the view panel, the script's `projection`), or
  // orthographic; the target and the scale on its plane stay.
  void SetPerspective(bool on);
  void HandleInput();
  void DrawUi();
  void DrawBrushPanel();
  void Frame();

  ViewerOptions options_;
  GLFWwindow* window_ = nullptr;
  bool imgui_ready_ = false;
  std::unique_ptr<LocalServer> local_server_;
  std::shared_ptr<grpc::Channel> channel_;
  std::optional<client::SessionHandle> session_;
  std::unique_ptr<client::WatchStream> watch_;
  std::uint64_t expected_version_ = 0;  // latest version known to exist
  std::uint64_t shown_version_ = 0;
  bool shown_any_ = false;
  bool style_dirty_ = true;
  std::unique_ptr<SplatView> splats_;
  SplatStyle style_;
  render::View view_;
  Camera camera_;
  bool camera_fitted_ = false;
  double perspective_fov_ = kDefaultFieldOfView;  // the field of view when perspective is on
  Brush brush_;
  bool brush_given_ = false;  // by a script or the pointer; else EnsureBrush sizes one
  bool brush_mode_ = false;   // left drag strokes instead of orbiting (B)
  bool open_panels_ = false;  // every panel and tool open (the script's ui-frames)
  bool follow_surface_ = true;
  int stroke_action_ = 0;  // index into stroke_actions_
  std::vector<std::string> stroke_actions_;
  std::unique_ptr<Stroke> stroke_;
  std::string client_name_;
  std::uint64_t next_request_id_ = 1;
  DepthWindow pointer_depth_;  // read after drawing the splats, used by the next frame
  std::unique_ptr<BrushOverlay> overlay_;
  CallQueue calls_;
  std::vector<PointId> selection_;  // this client's selection as mirrored here, ascending

  std::vector<ToolForm> forms_;
  int panel_scope_ = 0;  // all, selection, brush
  struct ToolRun {
    std::string tool;
    std::unique_ptr<client::EditStream> edits;
    std::uint64_t request_id = 0;
    bool cancelled = false;
    double fraction = 0.0;  // the latest progress
    std::string stage;
  };
  std::unique_ptr<ToolRun> run_;

  OutlierCut outlier_cut_;
  bool preview_on_ = false;
  struct PreviewBox {
    std::mutex mu;
    std::optional<client::OutlierPreview> fetched;  // the latest answer not taken yet
  };
  std::shared_ptr<PreviewBox> preview_box_ = std::make_shared<PreviewBox>();
  CallQueue preview_calls_;
  std::optional<client::OutlierPreview> preview_;  // the scores the cut applies to
  client::SessionHandle::Params preview_params_;   // of the latest fetch asked for
  std::uint64_t preview_asked_version_ = 0;
  bool preview_asked_ = false;
  OutlierCut preview_cut_;            // the cut of preview_ids_
  std::vector<PointId> preview_ids_;  // ascending

  std::optional<PointId> picked_;
  std::string picked_text_;                      // DescribePoint of picked_
  std::optional<Eigen::Vector2d> pick_pending_;  // a click to pick at after the next draw
  bool drag_moved_ = false;

  std::string presence_label_;
  CallQueue presence_calls_;
  std::chrono::steady_clock::time_point presence_sent_{};
  std::optional<Brush> presence_brush_;  // as last sent (none: no brush shown)
  bool presence_any_ = false;            // an update was sent on this session
  std::string status_line_;
  // Mouse drag state.
  int drag_button_ = -1;
  double drag_x_ = 0.0, drag_y_ = 0.0;
  double frame_ms_ = 0.0;
};

}  // namespace scanclean::viewer

#endif  // SCANCLEAN_CLIENT_VIEWER_VIEWER_APP_H_
