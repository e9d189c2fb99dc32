#include "client/cli/commands.h"

#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <iostream>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "client/cli/backend.h"
#include "client/cli/embedded_backend.h"
#include "client/cli/local_commands.h"
#include "client/cli/output.h"
#include "client/cli/progress.h"
#include "client/cli/remote_backend.h"
#include "client/cli/watch_command.h"
#include "server/core/io/point_file.h"
#include "server/core/memory.h"
#include "server/tools/registry.h"

namespace scanclean::cli {
namespace {

struct GlobalFlags {
  std::string data_dir;
  std::string server;  // HOST:PORT: remote mode
  bool json = false;
  bool quiet = false;
  int verbose = 0;
};

// Opens the backend on first use, so that file-only commands need no data dir.
class Context {
 public:
  explicit Context(const GlobalFlags& flags) : flags_(flags), printer_(flags.json, flags.quiet) {}

  const Printer& printer() const { return printer_; }
  absl::StatusOr<Backend*> backend() {
    if (backend_ == nullptr && !Server().empty()) {
      std::unique_ptr<RemoteBackend> remote = OpenRemoteBackend(Server());
      remote_ = remote.get();
      backend_ = std::move(remote);
    }
    if (backend_ == nullptr) {
      absl::StatusOr<std::unique_ptr<Backend>> opened = OpenEmbeddedBackend(DataDir());
      if (!opened.ok()) return opened.status();
      backend_ = *std::move(opened);
    }
    return backend_.get();
  }
  // The remote backend, or null in embedded mode.
  RemoteBackend* remote() {
    if (Server().empty()) return nullptr;
    if (!backend().ok()) return nullptr;
    return remote_;
  }
  // --server, else $SCANCLEAN_SERVER; empty: embedded mode.
  std::string Server() const {
    if (!flags_.server.empty()) return flags_.server;
    if (const char* env = std::getenv("SCANCLEAN_SERVER"); env != nullptr && *env != '\0')
      return env;
    return "";
  }
  std::string DataDir() const {
    if (!flags_.data_dir.empty()) return flags_.data_dir;
    if (const char* env = std::getenv("SCANCLEAN_DATA_DIR"); env != nullptr && *env != '\0')
      return env;
    return "scanclean-data";
  }
  // A progress bar only for people watching a terminal.
  bool ShowProgress() const {
    return !flags_.json && !flags_.quiet && Progress::StderrIsTerminal();
  }

 private:
  const GlobalFlags& flags_;
  Printer printer_;
  std::unique_ptr<Backend> backend_;
  RemoteBackend* remote_ = nullptr;
};

// Splits "key=value" words into parameters.
absl::StatusOr<ToolParams> ParseParams(const std::vector<std::string>& words) {
  ToolParams params;
  for (const std::string& word : words) {
    const std::size_t eq = word.find('=');
    if (eq == std::string::npos || eq == 0) {
      return absl::InvalidArgumentError(absl::StrCat("parameter '", word, "': expected key=value"));
    }
    if (!params.emplace(word.substr(0, eq), word.substr(eq + 1)).second) {
      return absl::InvalidArgumentError(
          absl::StrCat("parameter '", word.substr(0, eq), "' given twice"));
    }
  }
  return params;
}

// Adds the scope flags to a tool's parameters.
absl::Status AddScope(const std::string& brush, bool selection, ToolParams* params) {
  if (!brush.empty() && selection) {
    return absl::InvalidArgumentError("--brush and --selection exclude each other");
  }
  if (!brush.empty()) {
    if (absl::StatusOr<Brush> parsed = ParseBrush(brush); !parsed.ok()) return parsed.status();
    (*params)["brush"] = brush;
  }
  if (selection) (*params)["scope"] = "selection";
  return absl::OkStatus();
}

absl::StatusOr<Rgba> ParseColor(const std::string& spec) {
  if (spec == "white") return Rgba{255, 255, 255, 255};
  if (spec == "black") return Rgba{0, 0, 0, 255};
  if (spec == "light") return Rgba{250, 250, 250, 255};
  if (spec == "dark") return Rgba{28, 30, 34, 255};
  std::string hex = spec;
  if (!hex.empty() && hex[0] == '#') hex = hex.substr(1);
  unsigned value = 0;
  if (hex.size() == 6 && absl::SimpleHexAtoi(hex, &value)) {
    return Rgba{static_cast<std::uint8_t>(value >> 16), static_cast<std::uint8_t>(value >> 8),
                static_cast<std::uint8_t>(value), 255};
  }
  return absl::InvalidArgumentError(
      absl::StrCat("colour '", spec, "': expected #rrggbb, white, black, light or dark"));
}

bool LooksLikeFile(const std::string& arg) {
  std::error_code ec;
  return FormatFromPath(arg) != PointFormat::kUnknown && std::filesystem::is_regular_file(arg, ec);
}

// A render input: a point file when one exists at that path, else a session.
absl::StatusOr<RenderInput> LoadRenderInput(Context& ctx, const std::string& arg) {
  RenderInput in;
  if (LooksLikeFile(arg)) {
    Progress progress(ctx.ShowProgress());
    absl::StatusOr<PointSet> points = ReadPointFile(arg, {}, nullptr, progress.interrupter());
    if (!points.ok()) return points.status();
    in.name = std::filesystem::path(arg).stem().string();
    in.points = *std::move(points);
    return in;
  }
  absl::StatusOr<Backend*> backend = ctx.backend();
  if (!backend.ok()) return backend.status();
  absl::StatusOr<FetchResult> fetched = (*backend)->Fetch(arg);
  if (!fetched.ok()) return fetched.status();
  absl::StatusOr<InfoResult> info = (*backend)->Info(arg);
  in.name = info.ok() ? info->name : arg;
  in.points = std::move(fetched->points);
  in.selection = std::move(fetched->selection);
  return in;
}

using Handler = std::function<absl::Status(Context&)>;

// Runs `fn` against the backend, printing its result.
template <typename Fn>
absl::Status WithBackend(Context& ctx, Fn&& fn) {
  absl::StatusOr<Backend*> backend = ctx.backend();
  if (!backend.ok()) return backend.status();
  return fn(**backend);
}

template <typename Result>
absl::Status Print(Context& ctx, const absl::StatusOr<Result>& r) {
  if (!r.ok()) return r.status();
  ctx.printer().Result(ToJson(*r), HumanLine(*r));
  return absl::OkStatus();
}

bool WantsJson(int argc, char** argv) {
  for (int i = 1; i < argc; ++i) {
    if (std::string_view(argv[i]) == "--json") return true;
  }
  return false;
}

void SetUpLogging(const GlobalFlags& flags) {
  // Logs go to stderr: stdout carries results only.
  auto logger = spdlog::stderr_color_mt("scanclean");
  spdlog::set_default_logger(logger);
  spdlog::level::level_enum level = spdlog::level::warn;
  if (flags.quiet) level = spdlog::level::err;
  if (flags.verbose == 1) level = spdlog::level::info;
  if (flags.verbose >= 2) level = spdlog::level::debug;
  spdlog::set_level(level);
}

}  // namespace

int RunScanclean(int argc, char** argv) {
  // Embedded mode runs the tools in this process (see KeepFreedMemory).
  KeepFreedMemory();
  GlobalFlags flags;
  CLI::App app{"scanclean: clean 3D scans (point clouds) from the command line"};
  app.require_subcommand(1);
  app.fallthrough();
  app.add_option("--data-dir", flags.data_dir,
                 "where sessions are kept (default: $SCANCLEAN_DATA_DIR, else ./scanclean-data)");
  app.add_option("--server", flags.server,
                 "HOST:PORT of a scanclean-server: remote mode (default: $SCANCLEAN_SERVER)");
  app.add_flag("--json", flags.json, "print one JSON object per result on stdout");
  app.add_flag("-q,--quiet", flags.quiet, "print nothing but errors (and --json results)");
  app.add_flag("-v,--verbose", flags.verbose, "more log output on stderr (repeat for more)");

  std::vector<std::pair<CLI::App*, Handler>> commands;
  auto command = [&](const std::string& name, const std::string& help, Handler handler) {
    CLI::App* sub = app.add_subcommand(name, help);
    commands.emplace_back(sub, std::move(handler));
    return sub;
  };

  // --- Sessions ---------------------------------------------------------------------------
  std::string file, session, name;
  bool ascii = false;
  CLI::App* import_cmd =
      command("import", "read a point file into a new session", [&](Context& ctx) {
        return WithBackend(ctx, [&](Backend& b) {
          Progress progress(ctx.ShowProgress());
          return Print(ctx, b.Import(file, name, progress.interrupter()));
        });
      });
  import_cmd->add_option("file", file, "point file (.ply .pcd .las .xyz .csv .txt .pts .obj)")
      ->required();
  import_cmd->add_option("--name", name, "session name (default: the file's stem)");

  CLI::App* export_cmd = command("export", "write a session to a point file", [&](Context& ctx) {
    return WithBackend(ctx, [&](Backend& b) {
      Progress progress(ctx.ShowProgress());
      return Print(ctx, b.Export(session, file, ascii, progress.interrupter()));
    });
  });
  export_cmd->add_option("session", session, "session id or name")->required();
  export_cmd->add_option("file", file, "output file; the extension picks the format")->required();
  export_cmd->add_flag("--ascii", ascii, "ascii PLY/PCD instead of binary");

  command("sessions", "list sessions", [&](Context& ctx) {
    return WithBackend(ctx, [&](Backend& b) { return Print(ctx, b.ListSessions()); });
  });

  CLI::App* delete_cmd =
      command("delete", "delete a session and its stored data", [&](Context& ctx) {
        return WithBackend(ctx, [&](Backend& b) -> absl::Status {
          if (absl::Status s = b.DeleteSession(session); !s.ok()) return s;
          ctx.printer().Result({{"deleted", session}}, absl::StrCat("deleted ", session));
          return absl::OkStatus();
        });
      });
  delete_cmd->add_option("session", session, "session id or name")->required();

  CLI::App* info_cmd = command(
      "info", "points, bounds, columns, history and selection of a session", [&](Context& ctx) {
        return WithBackend(ctx, [&](Backend& b) { return Print(ctx, b.Info(session)); });
      });
  info_cmd->add_option("session", session, "session id or name")->required();

  // --- Editing ----------------------------------------------------------------------------
  std::string brush;
  bool use_selection = false;
  std::string add_brush, subtract_brush;
  bool clear = false, invert = false;
  CLI::App* select_cmd =
      command("select", "change the command line's selection", [&](Context& ctx) {
        const int ops = (add_brush.empty() ? 0 : 1) + (subtract_brush.empty() ? 0 : 1) +
                        (clear ? 1 : 0) + (invert ? 1 : 0);
        if (ops != 1) {
          return absl::InvalidArgumentError(
              "select: give exactly one of --add BRUSH, --subtract BRUSH, --clear, --invert");
        }
        SelectRequest request;
        if (!add_brush.empty() || !subtract_brush.empty()) {
          request.op = add_brush.empty() ? SelectRequest::Op::kSubtract : SelectRequest::Op::kAdd;
          absl::StatusOr<Brush> parsed = ParseBrush(add_brush.empty() ? subtract_brush : add_brush);
          if (!parsed.ok()) return parsed.status();
          request.brush = *parsed;
        } else {
          request.op = clear ? SelectRequest::Op::kClear : SelectRequest::Op::kInvert;
        }
        return WithBackend(ctx, [&](Backend& b) { return Print(ctx, b.Select(session, request)); });
      });
  select_cmd->add_option("session", session, "session id or name")->required();
  select_cmd->add_option("--add", add_brush, "add the points inside this brush");
  select_cmd->add_option("--subtract", subtract_brush, "remove the points inside this brush");
  select_cmd->add_flag("--clear", clear, "select nothing");
  select_cmd->add_flag("--invert", invert, "select exactly the points that were not selected");

  CLI::App* undo_cmd = command("undo", "undo the last edit (a new version)", [&](Context& ctx) {
    return WithBackend(ctx, [&](Backend& b) { return Print(ctx, b.Undo(session)); });
  });
  undo_cmd->add_option("session", session, "session id or name")->required();
  CLI::App* redo_cmd =
      command("redo", "redo the last undone edit (a new version)", [&](Context& ctx) {
        return WithBackend(ctx, [&](Backend& b) { return Print(ctx, b.Redo(session)); });
      });
  redo_cmd->add_option("session", session, "session id or name")->required();

  // Every registry tool is a command (`erase`, `normals`, ... `spray`), and `apply TOOL` runs
  // any of them; the parameters and their help come from the registry's declarations.
  std::vector<std::string> words;
  std::string tool_name;
  auto run_tool = [&](Context& ctx, const std::string& tool) -> absl::Status {
    absl::StatusOr<ToolParams> params = ParseParams(words);
    if (!params.ok()) return params.status();
    if (absl::Status s = AddScope(brush, use_selection, &*params); !s.ok()) return s;
    absl::StatusOr<ToolRequest> request = MakeToolRequest(tool, *params);
    if (!request.ok()) return request.status();
    return WithBackend(ctx, [&](Backend& b) {
      Progress progress(ctx.ShowProgress());
      return Print(ctx, b.ApplyTool(session, *request, progress.interrupter()));
    });
  };
  for (const ToolInfo& info : ListTools()) {
    const std::string t = info.name;
    CLI::App* sub = command(t, info.summary, [&, t](Context& ctx) { return run_tool(ctx, t); });
    sub->add_option("session", session, "session id or name")->required();
    sub->add_option("params", words, "tool parameters, key=value (below)");
    sub->add_option("--brush", brush, "only inside this brush (the same as brush=SPEC)");
    sub->add_flag("--selection", use_selection, "only the selected points (scope=selection)");
    sub->footer(absl::StrCat("Parameters (key=default  meaning (accepted values)):\n",
                             ToolParamsHuman(info)));
  }
  CLI::App* apply_cmd =
      command("apply", "run any registry tool on a session (see `scanclean tools`)",
              [&](Context& ctx) { return run_tool(ctx, tool_name); });
  apply_cmd->add_option("session", session, "session id or name")->required();
  apply_cmd->add_option("tool", tool_name, "tool name")->required();
  apply_cmd->add_option("params", words, "tool parameters, key=value");
  apply_cmd->add_option("--brush", brush, "only inside this brush");
  apply_cmd->add_flag("--selection", use_selection, "only the selected points");

  std::string classify_out;
  CLI::App* classify_cmd = command(
      "classify",
      "score outliers without removing them (key=value as for outliers); --out writes the "
      "scope's points with the scores",
      [&](Context& ctx) -> absl::Status {
        absl::StatusOr<ToolParams> params = ParseParams(words);
        if (!params.ok()) return params.status();
        if (absl::Status s = AddScope(brush, use_selection, &*params); !s.ok()) return s;
        absl::StatusOr<ToolRequest> request = MakeToolRequest("outliers", *params);
        if (!request.ok()) return request.status();
        if (!classify_out.empty() && FormatFromPath(classify_out) == PointFormat::kUnknown) {
          return absl::InvalidArgumentError(
              absl::StrCat("--out ", classify_out, ": unknown file extension"));
        }
        return WithBackend(ctx, [&](Backend& b) -> absl::Status {
          Progress progress(ctx.ShowProgress());
          absl::StatusOr<ClassifyResult> result =
              b.Classify(session, *request, !classify_out.empty(), progress.interrupter());
          if (result.ok() && !classify_out.empty()) {
            WriteOptions options;
            options.binary = !ascii;
            if (absl::Status s =
                    WritePointFile(result->scored, classify_out, options, progress.interrupter());
                !s.ok()) {
              return s;
            }
            result->file = classify_out;
          }
          return Print(ctx, result);
        });
      });
  classify_cmd->add_option("session", session, "session id or name")->required();
  classify_cmd->add_option("params", words,
                           "outliers parameters, key=value (k skip w_* mode threshold|percent)");
  classify_cmd->add_option("--brush", brush, "only inside this brush");
  classify_cmd->add_flag("--selection", use_selection, "only the selected points");
  classify_cmd->add_option("--out", classify_out,
                           "write the scored points here (outlier_* attributes); the extension "
                           "picks the format");
  classify_cmd->add_flag("--ascii", ascii, "ascii PLY/PCD for --out");

  std::string markdown_tool;
  CLI::App* tools_cmd =
      command("tools", "list the tools and their parameters", [&](Context& ctx) -> absl::Status {
        std::vector<ToolInfo> tools = ListTools();
        if (RemoteBackend* remote = ctx.remote(); remote != nullptr) {
          absl::StatusOr<std::vector<ToolInfo>> listed = remote->Tools();
          if (!listed.ok()) return listed.status();
          tools = *std::move(listed);
        }
        if (markdown_tool.empty()) {
          ctx.printer().Result(ToolsToJson(tools), ToolsHuman(tools));
          return absl::OkStatus();
        }
        for (const ToolInfo& t : tools) {
          if (t.name != markdown_tool) continue;
          std::cout << ToolParamsMarkdown(t) << std::endl;
          return absl::OkStatus();
        }
        return absl::InvalidArgumentError(
            absl::StrCat("tools --markdown: unknown tool '", markdown_tool, "'"));
      });
  tools_cmd->add_option("--markdown", markdown_tool,
                        "print the parameter table of TOOL as in docs/tools/*.md");

  WatchArgs watch;
  std::uint64_t until_version = 0;
  CLI::Option* until_opt = nullptr;
  CLI::App* watch_cmd =
      command("watch", "follow a session on a server, one line per change", [&](Context& ctx) {
        if (ctx.Server().empty()) {
          return absl::FailedPreconditionError(
              "watch needs a server: give --server HOST:PORT or set SCANCLEAN_SERVER");
        }
        if (until_opt != nullptr && until_opt->count() > 0) watch.until_version = until_version;
        return RunWatch(ctx.Server(), watch, ctx.printer());
      });
  watch_cmd->add_option("session", watch.session, "session id or name")->required();
  until_opt = watch_cmd->add_option("--until-version", until_version,
                                    "stop once the replica holds this version");
  watch_cmd->add_option("--from-version", watch.from_version,
                        "the version already held: deltas after it, no snapshot");
  watch_cmd->add_option("--out", watch.out, "write the replica to this point file at the end");
  watch_cmd->add_flag("--ascii", watch.ascii, "ascii PLY/PCD for --out");

  // --- Files ------------------------------------------------------------------------------
  CleanArgs clean;
  CLI::App* clean_cmd =
      command("clean", "one-shot pipeline from file to file, in memory", [&](Context& ctx) {
        Progress progress(ctx.ShowProgress());
        return RunClean(clean, ctx.printer(), progress.interrupter());
      });
  clean_cmd->add_option("input", clean.input, "input point file")->required();
  clean_cmd->add_option("output", clean.output, "output point file")->required();
  clean_cmd->add_option("--step", clean.steps, "\"TOOL key=value ...\", repeatable, run in order")
      ->required()
      ->expected(1)
      ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
  clean_cmd->add_flag("--ascii", clean.ascii, "ascii PLY/PCD instead of binary");

  std::string render_input, compare_input, view = "front", size = "1024x768", color_by = "auto",
                                           shading = "auto", up = "z", background = "light",
                                           captions;
  RenderArgs render_args;
  bool perspective = false;
  CLI::App* render_cmd =
      command("render", "render a session or file to a PNG (no display needed)",
              [&](Context& ctx) -> absl::Status {
                render::RenderOptions& o = render_args.options;
                absl::StatusOr<render::View> v = render::ParseView(view);
                if (!v.ok()) return v.status();
                o.view = *v;
                o.view.perspective = perspective;
                absl::StatusOr<std::pair<int, int>> wh = render::ParseSize(size);
                if (!wh.ok()) return wh.status();
                o.width = wh->first;
                o.height = wh->second;
                absl::StatusOr<render::ColorBy> cb = render::ParseColorBy(color_by);
                if (!cb.ok()) return cb.status();
                o.color_by = *cb;
                absl::StatusOr<render::Shading> sh = render::ParseShading(shading);
                if (!sh.ok()) return sh.status();
                o.shading = *sh;
                absl::StatusOr<render::UpAxis> ax = render::ParseUpAxis(up);
                if (!ax.ok()) return ax.status();
                o.up = *ax;
                absl::StatusOr<Rgba> bg = ParseColor(background);
                if (!bg.ok()) return bg.status();
                o.background = *bg;
                if (!captions.empty()) render_args.captions = absl::StrSplit(captions, ',');
                std::vector<RenderInput> inputs;
                for (const std::string* arg : {&render_input, &compare_input}) {
                  if (arg->empty()) continue;
                  absl::StatusOr<RenderInput> in = LoadRenderInput(ctx, *arg);
                  if (!in.ok()) return in.status();
                  inputs.push_back(*std::move(in));
                }
                if (!render_args.captions.empty() && render_args.captions.size() != inputs.size()) {
                  return absl::InvalidArgumentError(
                      absl::StrCat("--captions: expected ", inputs.size(), " captions"));
                }
                return RunRender(inputs, render_args, ctx.printer());
              });
  render_cmd->add_option("input", render_input, "session id or name, or a point file")->required();
  render_cmd->add_option("-o,--output", render_args.output, "PNG file to write")->required();
  render_cmd->add_option("--view", view, "front|back|left|right|top|bottom|iso or AZ,EL degrees");
  render_cmd->add_option("--size", size, "WxH of each panel");
  render_cmd->add_option("--color-by", color_by,
                         "auto|rgb|normal|height|label[:NAME]|selection|attribute:NAME, or a "
                         "bare attribute NAME");
  render_cmd->add_option("--compare", compare_input,
                         "a second session or file, drawn side by side");
  render_cmd->add_option("--captions", captions, "comma-separated panel captions");
  render_cmd->add_option("--shading", shading, "auto|lambert|depth|flat");
  render_cmd->add_option("--up", up, "the up axis of the data: z or y");
  render_cmd->add_option("--background", background, "#rrggbb, white, black, light or dark");
  render_cmd->add_option("--splat-scale", render_args.options.splat_scale,
                         "multiplies splat radii");
  render_cmd->add_option("--point-size", render_args.options.point_size_px,
                         "fixed splat radius in pixels");
  render_cmd->add_flag("--perspective", perspective, "perspective instead of orthographic");

  GenerateArgs generate;
  std::string shape = "sphere", center, cluster_size, hover;
  bool no_colors = false;
  CLI::App* generate_cmd = command(
      "generate", "write a synthetic scan with known defects", [&](Context& ctx) -> absl::Status {
        SampleScanOptions& o = generate.options;
        if (!ParseSampleShape(shape, &o.shape)) {
          return absl::InvalidArgumentError(
              absl::StrCat("shape '", shape, "': expected sphere, torus, heightfield or block"));
        }
        auto numbers = [](const std::string& spec, std::size_t n,
                          const char* what) -> absl::StatusOr<std::vector<double>> {
          std::vector<double> v;
          for (absl::string_view part : absl::StrSplit(spec, ',')) {
            double x = 0;
            if (!absl::SimpleAtod(part, &x)) break;
            v.push_back(x);
          }
          if (v.size() != n) {
            return absl::InvalidArgumentError(
                absl::StrCat(what, " '", spec, "': expected ", n, " comma-separated numbers"));
          }
          return v;
        };
        if (!center.empty()) {
          absl::StatusOr<std::vector<double>> c = numbers(center, 3, "--center");
          if (!c.ok()) return c.status();
          o.center = Eigen::Vector3d((*c)[0], (*c)[1], (*c)[2]);
        }
        if (!cluster_size.empty()) {
          absl::StatusOr<std::vector<double>> c = numbers(cluster_size, 2, "--cluster-size");
          if (!c.ok()) return c.status();
          o.cluster_min = static_cast<int>((*c)[0]);
          o.cluster_max = static_cast<int>((*c)[1]);
        }
        if (!hover.empty()) {
          absl::StatusOr<std::vector<double>> c = numbers(hover, 2, "--hover");
          if (!c.ok()) return c.status();
          o.hover_min = (*c)[0];
          o.hover_max = (*c)[1];
        }
        o.colors = !no_colors;
        return RunGenerate(generate, ctx.printer());
      });
  generate_cmd->add_option("output", generate.output, "output point file")->required();
  generate_cmd->add_option("--preset", generate.preset,
                           "demo: a sphere on a ground plate with junk");
  generate_cmd->add_option("--shape", shape, "sphere|torus|heightfield|block");
  generate_cmd->add_option("--points", generate.options.points, "surface points");
  generate_cmd->add_option("--size", generate.options.size,
                           "shape size (sphere radius), world units");
  generate_cmd->add_option("--center", center, "x,y,z translation");
  generate_cmd->add_option("--noise", generate.options.noise,
                           "Gaussian sigma, fraction of the bbox diagonal");
  generate_cmd->add_option("--density", generate.options.density_variation,
                           "density falloff factor along x (>= 1)");
  generate_cmd->add_option("--outliers", generate.options.uniform_outliers,
                           "scattered outliers, fraction of points");
  generate_cmd->add_option("--clusters", generate.options.clustered_outliers,
                           "clustered outliers, fraction of points");
  generate_cmd->add_option("--cluster-size", cluster_size, "MIN,MAX points per cluster");
  generate_cmd->add_option("--hover", hover, "MIN,MAX cluster height above the surface, spacings");
  generate_cmd->add_option("--holes", generate.options.holes, "disc holes");
  generate_cmd->add_option("--hole-radius", generate.options.hole_radius,
                           "hole radius, fraction of size");
  generate_cmd->add_flag("--normals", generate.options.normals, "write exact normals");
  generate_cmd->add_flag("--no-colors", no_colors, "no colour column");
  generate_cmd->add_option("--seed", generate.options.seed, "random seed");
  generate_cmd->add_flag("--ascii", generate.ascii, "ascii PLY/PCD instead of binary");

  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    const Printer printer(WantsJson(argc, argv), false);
    return printer.Error(absl::InvalidArgumentError(e.what()));
  }

  SetUpLogging(flags);
  Context ctx(flags);
  for (auto& [sub, handler] : commands) {
    if (!sub->parsed()) continue;
    absl::Status status;
    try {
      status = handler(ctx);
    } catch (const std::exception& e) {
      status = absl::InternalError(e.what());
    }
    return status.ok() ? 0 : ctx.printer().Error(status);
  }
  return ctx.printer().Error(absl::InvalidArgumentError("no command given"));
}

}  // namespace scanclean::cli
