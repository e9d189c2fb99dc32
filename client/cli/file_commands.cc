// The file commands: `clean` (a one-shot pipeline), `render` (pictures of files or sessions)
// and `generate` (synthetic scans); the work itself is in local_commands.cc (docs/cli.md).
#include <filesystem>
#include <memory>
#include <string>
#include <system_error>
#include <utility>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "client/cli/cli_context.h"
#include "client/cli/local_commands.h"
#include "client/cli/progress.h"
#include "server/core/io/point_file.h"

namespace scanclean::cli {
namespace {

void AddClean(CommandSet& commands) {
  auto args = std::make_shared<CleanArgs>();
  CLI::App* sub =
      commands.Add("clean", "one-shot pipeline from file to file, in memory", [args](Context& ctx) {
        Progress progress(ctx.ShowProgress());
        return RunClean(*args, ctx.printer(), progress.interrupter());
      });
  sub->add_option("input", args->input, "input point file")->required();
  sub->add_option("output", args->output, "output point file")->required();
  sub->add_option("--step", args->steps, "\"TOOL key=value ...\", repeatable, run in order")
      ->required()
      ->expected(1)
      ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
  sub->add_flag("--ascii", args->ascii, "ascii PLY/PCD instead of binary");
}

// --- render ---------------------------------------------------------------------------------

struct RenderCommandArgs {
  std::string input;
  std::string compare;
  std::string view = "front";
  std::string size = "1024x768";
  std::string color_by = "auto";
  std::string shading = "auto";
  std::string up = "z";
  std::string background = "light";
  std::string captions;
  bool perspective = false;
  RenderArgs render;
};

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

// Fills the renderer's options from the words of the command line.
absl::Status ParseRenderOptions(const RenderCommandArgs& args, render::RenderOptions* o) {
  absl::StatusOr<render::View> view = render::ParseView(args.view);
  if (!view.ok()) return view.status();
  o->view = *view;
  o->view.perspective = args.perspective;
  absl::StatusOr<std::pair<int, int>> wh = render::ParseSize(args.size);
  if (!wh.ok()) return wh.status();
  o->width = wh->first;
  o->height = wh->second;
  absl::StatusOr<render::ColorBy> color_by = render::ParseColorBy(args.color_by);
  if (!color_by.ok()) return color_by.status();
  o->color_by = *color_by;
  absl::StatusOr<render::Shading> shading = render::ParseShading(args.shading);
  if (!shading.ok()) return shading.status();
  o->shading = *shading;
  absl::StatusOr<render::UpAxis> up = render::ParseUpAxis(args.up);
  if (!up.ok()) return up.status();
  o->up = *up;
  absl::StatusOr<Rgba> background = ParseColor(args.background);
  if (!background.ok()) return background.status();
  o->background = *background;
  return absl::OkStatus();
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

absl::Status RunRenderCommand(Context& ctx, RenderCommandArgs& args) {
  if (absl::Status s = ParseRenderOptions(args, &args.render.options); !s.ok()) return s;
  if (absl::Status s = CheckPngPath(args.render.output); !s.ok()) return s;
  if (!args.captions.empty()) args.render.captions = absl::StrSplit(args.captions, ',');
  std::vector<RenderInput> inputs;
  for (const std::string* arg : {&args.input, &args.compare}) {
    if (arg->empty()) continue;
    absl::StatusOr<RenderInput> in = LoadRenderInput(ctx, *arg);
    if (!in.ok()) return in.status();
    inputs.push_back(*std::move(in));
  }
  if (!args.render.captions.empty() && args.render.captions.size() != inputs.size()) {
    return absl::InvalidArgumentError(
        absl::StrCat("--captions: expected ", inputs.size(), " captions"));
  }
  return RunRender(std::move(inputs), args.render, ctx.printer());
}

void AddRender(CommandSet& commands) {
  auto args = std::make_shared<RenderCommandArgs>();
  CLI::App* sub = commands.Add("render", "render a session or file to a PNG (no display needed)",
                               [args](Context& ctx) { return RunRenderCommand(ctx, *args); });
  sub->add_option("input", args->input, "session id or name, or a point file")->required();
  sub->add_option("-o,--output", args->render.output, "PNG file to write")->required();
  sub->add_option("--view", args->view, "front|back|left|right|top|bottom|iso or AZ,EL degrees");
  sub->add_option("--size", args->size, "WxH of each panel");
  sub->add_option("--color-by", args->color_by,
                  "auto|rgb|normal|height|label[:NAME]|selection|attribute:NAME, or a "
                  "bare attribute NAME");
  sub->add_option("--compare", args->compare, "a second session or file, drawn side by side");
  sub->add_option("--captions", args->captions, "comma-separated panel captions");
  sub->add_option("--shading", args->shading, "auto|lambert|depth|flat");
  sub->add_option("--up", args->up, "the up axis of the data: z or y");
  sub->add_option("--background", args->background, "#rrggbb, white, black, light or dark");
  sub->add_option("--splat-scale", args->render.options.splat_scale, "multiplies splat radii");
  sub->add_option("--point-size", args->render.options.point_size_px,
                  "fixed splat radius in pixels");
  sub->add_flag("--perspective", args->perspective, "perspective instead of orthographic");
}

// --- generate -------------------------------------------------------------------------------

struct GenerateCommandArgs {
  GenerateArgs generate;
  std::string shape = "sphere";
  std::string center;
  std::string cluster_size;
  std::string hover;
  bool no_colors = false;
};

// `n` comma-separated numbers of option `what`.
absl::StatusOr<std::vector<double>> ParseNumbers(const std::string& spec, std::size_t n,
                                                 const char* what) {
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
}

absl::Status RunGenerateCommand(Context& ctx, GenerateCommandArgs& args) {
  SampleScanOptions& o = args.generate.options;
  if (!ParseSampleShape(args.shape, &o.shape)) {
    return absl::InvalidArgumentError(
        absl::StrCat("shape '", args.shape, "': expected sphere, torus, heightfield or block"));
  }
  if (!args.center.empty()) {
    absl::StatusOr<std::vector<double>> c = ParseNumbers(args.center, 3, "--center");
    if (!c.ok()) return c.status();
    o.center = Eigen::Vector3d((*c)[0], (*c)[1], (*c)[2]);
  }
  if (!args.cluster_size.empty()) {
    absl::StatusOr<std::vector<double>> c = ParseNumbers(args.cluster_size, 2, "--cluster-size");
    if (!c.ok()) return c.status();
    o.cluster_min = static_cast<int>((*c)[0]);
    o.cluster_max = static_cast<int>((*c)[1]);
  }
  if (!args.hover.empty()) {
    absl::StatusOr<std::vector<double>> c = ParseNumbers(args.hover, 2, "--hover");
    if (!c.ok()) return c.status();
    o.hover_min = (*c)[0];
    o.hover_max = (*c)[1];
  }
  o.colors = !args.no_colors;
  return RunGenerate(args.generate, ctx.printer());
}

void AddGenerate(CommandSet& commands) {
  auto args = std::make_shared<GenerateCommandArgs>();
  SampleScanOptions& o = args->generate.options;
  CLI::App* sub = commands.Add("generate", "write a synthetic scan with known defects",
                               [args](Context& ctx) { return RunGenerateCommand(ctx, *args); });
  sub->add_option("output", args->generate.output, "output point file")->required();
  sub->add_option("--preset", args->generate.preset, "demo: a sphere on a ground plate with junk");
  sub->add_option("--shape", args->shape, "sphere|torus|heightfield|block");
  sub->add_option("--points", o.points, "surface points");
  sub->add_option("--size", o.size, "shape size (sphere radius), world units");
  sub->add_option("--center", args->center, "x,y,z translation");
  sub->add_option("--noise", o.noise, "Gaussian sigma, fraction of the bbox diagonal");
  sub->add_option("--density", o.density_variation, "density falloff factor along x (>= 1)");
  sub->add_option("--outliers", o.uniform_outliers, "scattered outliers, fraction of points");
  sub->add_option("--clusters", o.clustered_outliers, "clustered outliers, fraction of points");
  sub->add_option("--cluster-size", args->cluster_size, "MIN,MAX points per cluster");
  sub->add_option("--hover", args->hover, "MIN,MAX cluster height above the surface, spacings");
  sub->add_option("--holes", o.holes, "disc holes");
  sub->add_option("--hole-radius", o.hole_radius, "hole radius, fraction of size");
  sub->add_flag("--normals", o.normals, "write exact normals");
  sub->add_flag("--no-colors", args->no_colors, "no colour column");
  sub->add_option("--seed", o.seed, "random seed");
  sub->add_flag("--ascii", args->generate.ascii, "ascii PLY/PCD instead of binary");
}

}  // namespace

void AddFileCommands(CommandSet& commands) {
  AddClean(commands);
  AddRender(commands);
  AddGenerate(commands);
}

}  // namespace scanclean::cli
