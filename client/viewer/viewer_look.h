// What the viewer's files share beside ViewerApp: its colours, the pace of presence updates,
// the names of the drag actions that are not tools, and small helpers.
#ifndef SCANCLEAN_CLIENT_VIEWER_VIEWER_LOOK_H_
#define SCANCLEAN_CLIENT_VIEWER_VIEWER_LOOK_H_

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/strings/str_format.h"
#include "client/lib/session_handle.h"
#include "server/core/brush.h"
#include "server/core/types.h"

namespace scanclean::viewer {

inline constexpr Rgba kBackground{250, 250, 250, 255};  // as `scanclean render`
inline constexpr Rgba kBrushColor{20, 110, 220, 255};
inline constexpr Rgba kBrushOffSurface{150, 150, 150, 255};
inline constexpr Rgba kOthersBrush{240, 140, 20, 255};
inline constexpr Rgba kPickedMarker{150, 40, 200, 255};
// The outlier preview (the points a cut would remove) in red, as the paper's Fig. 5; this
// viewer's selection in teal, told apart from the red by hue and by lightness (also for red-
// green colour blindness). A point in both shows the preview.
inline constexpr Rgba kPreviewColor{230, 30, 40, 255};
inline constexpr Rgba kSelectionColor{0, 165, 165, 255};
// Perspective's vertical field of view when it is switched on, in degrees.
inline constexpr double kDefaultFieldOfView = 40.0;

// Presence updates at most this often (the server's own minimum is 50 ms), and this often
// while nothing moves, so that the others do not forget this viewer (their timeout is 30 s).
inline constexpr auto kPresenceInterval = std::chrono::milliseconds(60);
inline constexpr auto kPresenceHeartbeat = std::chrono::seconds(10);

// What the tool panels' "apply" (and the script's `run`) acts on: index 0, 1, 2 of
// ViewerApp::PanelScope.
inline constexpr const char* kPanelScopes[] = {"all", "selection", "brush"};

// The non-tool actions of a drag.
inline constexpr char kSelectAdd[] = "select-add";
inline constexpr char kSelectSubtract[] = "select-subtract";

inline bool SameBrush(const Brush& a, const Brush& b) {
  return a.shape == b.shape && a.center == b.center && a.half_extents == b.half_extents &&
         a.rotation.coeffs() == b.rotation.coeffs();
}

inline std::string FormatPoint(const Eigen::Vector3d& p) {
  return absl::StrFormat("[%.9g,%.9g,%.9g]", p.x(), p.y(), p.z());
}

// What the answers of one stroke's tool requests add up to: the last version and the points
// removed, changed and added.
struct EditTotals {
  std::uint64_t version = 0, removed = 0, changed = 0, added = 0;
};

inline EditTotals SumResults(const std::vector<client::ToolResult>& results) {
  EditTotals t;
  for (const client::ToolResult& r : results) {
    t.version = std::max(t.version, r.version);
    t.removed += r.removed;
    t.changed += r.changed;
    t.added += r.added;
  }
  return t;
}

}  // namespace scanclean::viewer

#endif  // SCANCLEAN_CLIENT_VIEWER_VIEWER_LOOK_H_
