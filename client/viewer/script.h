// The viewer's headless script: one action per line (docs/viewer.md lists them).
#ifndef SCANCLEAN_CLIENT_VIEWER_SCRIPT_H_
#define SCANCLEAN_CLIENT_VIEWER_SCRIPT_H_

#include <Eigen/Core>
#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"

namespace scanclean::viewer {

struct ScriptLine {
  int number = 0;                  // 1-based line number in the script
  std::string text;                // the line as written (trimmed)
  std::vector<std::string> words;  // split at spaces and tabs
};

// The non-empty lines of `script` that are not comments ('#' first), split into words.
std::vector<ScriptLine> ParseScript(const std::string& script);

// "key=value" words from words[first] on, as a tool's parameters. InvalidArgument names the
// word without '=' or with an empty key.
absl::StatusOr<std::map<std::string, std::string>> ParseParams(
    const std::vector<std::string>& words, std::size_t first);

// "X,Y,Z" with finite numbers.
absl::StatusOr<Eigen::Vector3d> ParsePoint(const std::string& spec);
// "X,Y" with finite numbers (a pixel position, from the image's top-left corner).
absl::StatusOr<Eigen::Vector2d> ParsePixel(const std::string& spec);

// `stroke TOOL [key=value...] from X,Y,Z to X,Y,Z steps N`: the current brush moved along the
// segment, one request at each of N >= 1 evenly spaced centres (both ends included when
// N > 1; the midpoint when N = 1).
struct StrokeSpec {
  std::string tool;
  std::map<std::string, std::string> params;
  Eigen::Vector3d from = Eigen::Vector3d::Zero();
  Eigen::Vector3d to = Eigen::Vector3d::Zero();
  int steps = 1;
  // The brush centre of step i in [0, steps).
  Eigen::Vector3d Center(int i) const;
};
absl::StatusOr<StrokeSpec> ParseStroke(const std::vector<std::string>& words);

// `drag ACTION [key=value...] from X,Y to X,Y steps N`: the pointer pressed at pixel `from`,
// moved to N evenly spaced pixels ending at `to` (as StrokeSpec's centres), and released;
// the brush follows it as it follows the mouse, and ACTION (a tool, `select-add` or
// `select-subtract`) is sent where a mouse drag would send it.
struct DragSpec {
  std::string action;
  std::map<std::string, std::string> params;
  Eigen::Vector2d from = Eigen::Vector2d::Zero();
  Eigen::Vector2d to = Eigen::Vector2d::Zero();
  int steps = 1;
  // The pointer of step i in [0, steps).
  Eigen::Vector2d Pointer(int i) const;
};
absl::StatusOr<DragSpec> ParseDrag(const std::vector<std::string>& words);

}  // namespace scanclean::viewer

#endif  // SCANCLEAN_CLIENT_VIEWER_SCRIPT_H_
