// The viewer application: a window (or a hidden one, for scripts), a session on a server, a
// Replica kept current by a Watch stream on its own thread, and the splat view of it.
#ifndef SCANCLEAN_CLIENT_VIEWER_VIEWER_APP_H_
#define SCANCLEAN_CLIENT_VIEWER_VIEWER_APP_H_

#include <GLFW/glfw3.h>

#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "client/lib/session_handle.h"
#include "client/render/splat_renderer.h"
#include "client/viewer/camera.h"
#include "client/viewer/local_server.h"
#include "client/viewer/script.h"
#include "client/viewer/splat_view.h"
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
  // Waits until the replica has caught up with every version this viewer caused or was told
  // of, then uploads it if it changed.
  absl::Status Sync();
  // Uploads the replica when its version (or the style) changed; never waits.
  absl::Status Refresh(bool force);
  absl::Status ApplyTool(const std::string& tool, const client::SessionHandle::Params& params,
                         const client::Scope& scope);
  Eigen::AlignedBox3d ReplicaBounds() const;
  void FitCamera();
  void HandleInput();
  void DrawUi();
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
  Brush brush_;
  std::vector<PointId> highlighted_;
  std::string status_line_;
  // Mouse drag state.
  int drag_button_ = -1;
  double drag_x_ = 0.0, drag_y_ = 0.0;
  double frame_ms_ = 0.0;
};

}  // namespace scanclean::viewer

#endif  // SCANCLEAN_CLIENT_VIEWER_VIEWER_APP_H_
