#include "client/cli/local_commands.h"

#include <algorithm>
#include <cctype>
#include <chrono>
#include <filesystem>
#include <limits>
#include <system_error>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "server/core/io/file_bytes.h"
#include "server/core/io/point_file.h"
#include "server/core/normals.h"
#include "server/session/session.h"
#include "server/tools/registry.h"

namespace scanclean::cli {
namespace {

double MsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start)
      .count();
}

std::uint64_t FileBytes(const std::string& path) {
  std::error_code ec;
  const auto n = std::filesystem::file_size(path, ec);
  return ec ? 0 : n;
}

}  // namespace

absl::Status RunClean(const CleanArgs& args, const Printer& printer,
                      const Interrupter* interrupter) {
  const auto start = std::chrono::steady_clock::now();
  // Parse every step first, so that a typo fails before any work is done.
  std::vector<ToolRequest> requests;
  for (const std::string& step : args.steps) {
    absl::StatusOr<ToolRequest> request = ParseToolStep(step);
    if (!request.ok()) return request.status();
    requests.push_back(*std::move(request));
  }
  // ... and a path that cannot be written, before the input is read.
  if (absl::Status s = CheckOutputPath(args.output); !s.ok()) return s;
  ReadReport report;
  absl::StatusOr<PointSet> points = ReadPointFile(args.input, {}, &report, interrupter);
  if (!points.ok()) return points.status();
  for (const std::string& warning : report.warnings) printer.Warning(warning);
  const std::size_t read_points = points->size();
  const double read_ms = MsSince(start);

  std::unique_ptr<Session> session = Session::Create("clean", "clean", *std::move(points));
  for (std::size_t i = 0; i < requests.size(); ++i) {
    const auto step_start = std::chrono::steady_clock::now();
    const ToolRequest& request = requests[i];
    absl::StatusOr<ApplyResult> r = session->ApplyTool(
        request.tool, "cli",
        [&](const SessionView& view) { return RunTool(request, view, interrupter); });
    if (!r.ok()) {
      return absl::Status(r.status().code(), absl::StrCat("step ", i + 1, " (", request.tool,
                                                          "): ", r.status().message()));
    }
    const double ms = MsSince(step_start);
    nlohmann::json step_json = {{"step", i + 1},         {"tool", request.tool},
                                {"removed", r->removed}, {"changed", r->changed},
                                {"added", r->added},     {"points", r->points},
                                {"ms", RoundMs(ms)}};
    if (!r->stats.empty()) step_json["stats"] = StatsJson(r->stats);
    printer.Result(
        step_json,
        absl::StrFormat("step %d %s: removed %d, changed %d, added %d, %d points (%.1f ms)", i + 1,
                        request.tool, r->removed, r->changed, r->added, r->points, ms));
  }
  const auto write_start = std::chrono::steady_clock::now();
  auto [cleaned, version] = session->Snapshot();
  WriteOptions options;
  options.binary = !args.ascii;
  WriteReport written;
  if (absl::Status s = WritePointFile(cleaned, args.output, options, interrupter, &written);
      !s.ok()) {
    return s;
  }
  for (const std::string& warning : WriteWarnings(args.output, written)) printer.Warning(warning);
  const std::uint64_t bytes = FileBytes(args.output);
  const double write_ms = MsSince(write_start);
  nlohmann::json line = {{"file", args.output},
                         {"points", cleaned.size()},
                         {"bytes", bytes},
                         {"read_points", read_points},
                         {"read_ms", RoundMs(read_ms)},
                         {"ms", RoundMs(write_ms)},
                         {"total_ms", RoundMs(MsSince(start))}};
  AddWriteReport(written, &line);
  printer.Result(line, absl::StrFormat("wrote %d of %d points to %s (%d bytes, %.1f ms in all)%s",
                                       cleaned.size(), read_points, args.output, bytes,
                                       MsSince(start), WriteReportHuman(written)));
  return absl::OkStatus();
}

absl::Status RunGenerate(const GenerateArgs& args, const Printer& printer) {
  const auto start = std::chrono::steady_clock::now();
  if (absl::Status s = CheckOutputPath(args.output); !s.ok()) return s;
  SampleScanReport report;
  PointSet points;
  std::string shape;
  if (args.preset == "demo") {
    points = MakeDemoScan(args.options.seed, &report);
    shape = "demo";
  } else if (args.preset.empty() || args.preset == "none") {
    absl::StatusOr<PointSet> made = MakeSampleScan(args.options, &report);
    if (!made.ok()) return made.status();
    points = *std::move(made);
    shape = std::string(SampleShapeName(args.options.shape));
  } else {
    return absl::InvalidArgumentError(absl::StrCat("preset '", args.preset, "': expected demo"));
  }
  WriteOptions options;
  options.binary = !args.ascii;
  if (absl::Status s = WritePointFile(points, args.output, options); !s.ok()) return s;
  const std::uint64_t bytes = FileBytes(args.output);
  nlohmann::json line = {{"file", args.output},
                         {"shape", shape},
                         {"seed", args.options.seed},
                         {"points", points.size()},
                         {"surface", report.surface},
                         {"scattered_outliers", report.scattered_outliers},
                         {"clustered_outliers", report.clustered_outliers},
                         {"clusters", report.clusters},
                         {"spacing", report.spacing},
                         {"noise_sigma", report.noise_sigma},
                         {"bytes", bytes},
                         {"ms", RoundMs(MsSince(start))}};
  if (args.preset == "demo") line["junk_brush"] = FormatBrush(DemoJunkBox());
  printer.Result(
      line, absl::StrFormat("wrote %d points (%s: %d surface, %d scattered, %d clustered) to %s",
                            points.size(), shape, report.surface, report.scattered_outliers,
                            report.clustered_outliers, args.output));
  return absl::OkStatus();
}

namespace {

// Panels share one colour range, so that they compare point for point: the height range of
// every input, or the range of the attribute coloured by.
void ShareScalarRange(const std::vector<RenderInput>& inputs, const Eigen::AlignedBox3d& bounds,
                      render::RenderOptions* options) {
  if (inputs.size() < 2 || options->scalar_range.has_value()) return;
  const render::ColorBy::Kind kind = options->color_by.kind;
  if (kind == render::ColorBy::Kind::kHeight ||
      (kind == render::ColorBy::Kind::kAuto &&
       std::none_of(inputs.begin(), inputs.end(),
                    [](const RenderInput& in) { return in.points.has_colors(); }))) {
    if (!bounds.isEmpty()) {
      const int axis = options->up == render::UpAxis::kZ ? 2 : 1;
      options->scalar_range = std::make_pair(bounds.min()[axis], bounds.max()[axis]);
    }
  } else if (kind == render::ColorBy::Kind::kAttribute) {
    double lo = std::numeric_limits<double>::infinity(), hi = -lo;
    for (const RenderInput& in : inputs) {
      const int index = in.points.FindAttribute(options->color_by.attribute);
      if (index < 0) continue;
      for (Slot s = 0; s < in.points.slot_count(); ++s) {
        if (!in.points.is_live(s)) continue;
        lo = std::min(lo, in.points.attribute(index)[s]);
        hi = std::max(hi, in.points.attribute(index)[s]);
      }
    }
    if (lo <= hi) options->scalar_range = std::make_pair(lo, hi);
  }
}

// Points without normals get them when the picture needs them (colour by normal, Lambert
// shading asked for): estimated as the normals tool does at its defaults (k = 16, orientation
// propagated, docs/tools/normals.md). Returns a note for the panel, empty when none were needed.
absl::StatusOr<std::string> EnsureNormals(const render::RenderOptions& options, PointSet* points) {
  const bool needed = options.color_by.kind == render::ColorBy::Kind::kNormal ||
                      options.shading == render::Shading::kLambert;
  if (!needed || points->has_normals() || points->empty()) return std::string();
  const std::vector<Slot> slots = points->SlotsInIdOrder();
  const NormalOptions normal_options;
  absl::StatusOr<std::vector<Eigen::Vector3f>> normals =
      EstimateNormals(*points, slots, normal_options);
  if (!normals.ok()) return normals.status();
  points->EnableNormals();
  for (std::size_t i = 0; i < slots.size(); ++i)
    points->mutable_normals()[slots[i]] = (*normals)[i];
  return absl::StrCat("estimated (k=", normal_options.k, ")");
}

}  // namespace

absl::Status CheckPngPath(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  for (char& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  if (ext != ".png") {
    return absl::InvalidArgumentError(
        absl::StrCat("-o ", path, ": render writes PNG pictures; give a .png file name"));
  }
  return CheckWritable(path);
}

absl::Status RunRender(std::vector<RenderInput> inputs, const RenderArgs& args,
                       const Printer& printer) {
  const auto start = std::chrono::steady_clock::now();
  if (inputs.empty()) return absl::InvalidArgumentError("render: nothing to render");
  if (absl::Status s = CheckPngPath(args.output); !s.ok()) return s;
  render::RenderOptions options = args.options;
  Eigen::AlignedBox3d bounds;
  for (const RenderInput& in : inputs) bounds.extend(render::WorldBounds(in.points));
  if (!options.fit_bounds.has_value() && !bounds.isEmpty()) options.fit_bounds = bounds;
  ShareScalarRange(inputs, bounds, &options);
  std::vector<render::Image> panels;
  nlohmann::json panel_json = nlohmann::json::array();
  std::string note;
  for (RenderInput& in : inputs) {
    absl::StatusOr<std::string> estimated = EnsureNormals(options, &in.points);
    if (!estimated.ok()) return estimated.status();
    render::RenderStats stats;
    absl::StatusOr<render::Image> image =
        render::RenderPoints(in.points, options, in.selection, &stats);
    if (!image.ok()) {
      return absl::Status(image.status().code(),
                          absl::StrCat(in.name, ": ", image.status().message()));
    }
    panels.push_back(*std::move(image));
    note = stats.color_note;
    panel_json.push_back({{"input", in.name},
                          {"points", stats.points},
                          {"selected", in.selection.size()},
                          {"splats_drawn", stats.splats_drawn},
                          {"covered_pixels", stats.covered_pixels},
                          {"splat_radius_px", stats.splat_radius_px},
                          {"color", stats.color_note},
                          {"render_ms", RoundMs(stats.milliseconds)}});
    if (!estimated->empty()) panel_json.back()["normals"] = *estimated;
  }
  render::Image out;
  if (panels.size() == 1 && args.captions.empty()) {
    out = std::move(panels[0]);
  } else {
    std::vector<std::string> captions = args.captions;
    if (captions.empty()) {
      for (std::size_t i = 0; i < inputs.size(); ++i) {
        captions.push_back(absl::StrCat(inputs[i].name, "  ", inputs[i].points.size(), " points"));
      }
    }
    out = render::ComposeSideBySide(panels, captions, options.background, 8);
  }
  if (absl::Status s = render::WritePng(out, args.output); !s.ok()) return s;
  const double ms = MsSince(start);
  printer.Result(
      {{"file", args.output},
       {"width", out.width},
       {"height", out.height},
       {"bytes", FileBytes(args.output)},
       {"panels", panel_json},
       {"ms", RoundMs(ms)}},
      absl::StrFormat("rendered %d panel%s to %s (%dx%d, %s, %.1f ms)", panels.size(),
                      panels.size() == 1 ? "" : "s", args.output, out.width, out.height, note, ms));
  return absl::OkStatus();
}

}  // namespace scanclean::cli
