// Commands that work on files in this process, whatever the backend: the one-shot `clean`
// pipeline, `generate` and the picture part of `render`.
#ifndef SCANCLEAN_CLIENT_CLI_LOCAL_COMMANDS_H_
#define SCANCLEAN_CLIENT_CLI_LOCAL_COMMANDS_H_

#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "client/cli/output.h"
#include "client/render/splat_renderer.h"
#include "server/core/interrupter.h"
#include "server/core/point_set.h"
#include "server/core/sample_scan.h"

namespace scanclean::cli {

struct CleanArgs {
  std::string input;
  std::string output;
  std::vector<std::string> steps;  // "TOOL key=value ..."
  bool ascii = false;
};
// Reads `input`, runs the steps on an in-memory session, writes `output`. Prints one line per
// step and one for the write.
absl::Status RunClean(const CleanArgs& args, const Printer& printer,
                      const Interrupter* interrupter);

struct GenerateArgs {
  std::string output;
  std::string preset;  // "" or "demo"
  SampleScanOptions options;
  bool ascii = false;
};
absl::Status RunGenerate(const GenerateArgs& args, const Printer& printer);

// One picture input: a loaded point set with what to call it.
struct RenderInput {
  std::string name;
  PointSet points;
  std::vector<PointId> selection;
};

struct RenderArgs {
  std::string output;
  render::RenderOptions options;      // width/height are per panel
  std::vector<std::string> captions;  // per panel; empty: none for one panel, names for two
};
// Checks that `path` names a .png file that can be written (the errors RunRender would give).
absl::Status CheckPngPath(const std::string& path);

// Renders one input, or several side by side with a shared camera and colour range, to a
// .png file. Inputs without normals get estimated ones when the picture needs normals.
absl::Status RunRender(std::vector<RenderInput> inputs, const RenderArgs& args,
                       const Printer& printer);

}  // namespace scanclean::cli

#endif  // SCANCLEAN_CLIENT_CLI_LOCAL_COMMANDS_H_
