// scanclean-viewer: the interactive thin client of a scanclean session (docs/viewer.md).
//
//   scanclean-viewer --server HOST:PORT SESSION    join a session
//   scanclean-viewer scan.ply                      a private server, the file opened in it
//   scanclean-viewer --script FILE|- [...]         headless: one action per line
#include <csignal>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <sstream>
#include <string>

#include "CLI/CLI.hpp"
#include "absl/strings/str_format.h"
#include "client/viewer/script.h"
#include "client/viewer/viewer_app.h"

namespace {

// SIGINT / SIGTERM close the window, so that the private server is stopped and its temporary
// directory removed on the way out.
volatile std::sig_atomic_t g_stop = 0;
void OnSignal(int) { g_stop = 1; }

}  // namespace

int main(int argc, char** argv) {
  using scanclean::viewer::ViewerApp;
  using scanclean::viewer::ViewerOptions;
  CLI::App app{"scanclean-viewer: see, brush and clean a scanclean session"};
  std::string server;
  std::string target;
  std::string script_path;
  std::string size = "1280x720";
  ViewerOptions options;
  app.add_option("target", target, "SESSION (with --server) or a point file to open");
  app.add_option("--server", server, "HOST:PORT of a running scanclean-server");
  app.add_option("--script", script_path,
                 "run the actions of FILE (- for stdin) without a visible window, then exit");
  app.add_option("--size", size, "window size WxH");
  app.add_option("--view", options.view,
                 "initial view: front|back|left|right|top|bottom|iso|AZ,EL");
  app.add_option("--up", options.up, "up axis of the scan: z or y");
  app.add_option("--color-by", options.color, "auto|rgb|normal|height|attribute:NAME|label");
  app.add_option("--point-budget", options.point_budget, "points drawn per frame at most")
      ->check(CLI::PositiveNumber);
  app.add_option("--server-binary", options.server_binary,
                 "scanclean-server to start for a file (default: beside this program)");
  CLI11_PARSE(app, argc, argv);

  absl::StatusOr<std::pair<int, int>> wh = scanclean::render::ParseSize(size);
  if (!wh.ok()) {
    absl::FPrintF(stderr, "scanclean-viewer: %s\n", wh.status().ToString());
    return 2;
  }
  options.width = wh->first;
  options.height = wh->second;
  options.hidden = !script_path.empty();

  std::vector<scanclean::viewer::ScriptLine> lines;
  if (!script_path.empty()) {
    std::stringstream text;
    if (script_path == "-") {
      text << std::cin.rdbuf();
    } else {
      std::ifstream in(script_path);
      if (!in) {
        absl::FPrintF(stderr, "scanclean-viewer: cannot read the script %s\n", script_path);
        return 2;
      }
      text << in.rdbuf();
    }
    lines = scanclean::viewer::ParseScript(text.str());
  }

  std::signal(SIGINT, OnSignal);
  std::signal(SIGTERM, OnSignal);
  ViewerApp viewer;
  absl::Status status = viewer.Init(options);
  if (status.ok() && !server.empty()) {
    if (target.empty()) {
      absl::FPrintF(stderr, "scanclean-viewer: --server needs a SESSION\n");
      return 2;
    }
    status = viewer.Connect(server, target);
  } else if (status.ok() && !target.empty()) {
    status = viewer.Open(target);
  }
  if (!status.ok()) {
    absl::FPrintF(stderr, "scanclean-viewer: %s\n", status.ToString());
    return 1;
  }
  return script_path.empty() ? viewer.RunInteractive([] { return g_stop != 0; })
                             : viewer.RunScript(lines);
}
