#include "server/tools/registry.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <optional>
#include <set>
#include <utility>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "server/core/status_util.h"
#include "server/tools/eraser.h"
#include "server/tools/normals_tool.h"
#include "server/tools/outliers.h"
#include "server/tools/radii_tool.h"
#include "server/tools/relax.h"
#include "server/tools/smoother.h"
#include "server/tools/spray.h"

namespace scanclean {
namespace {

using RunFn = std::function<absl::StatusOr<Edit>(const ToolParams&, const PointView&,
                                                 std::span<const Slot>, const Interrupter*)>;
using CheckFn = std::function<absl::Status(const ToolParams&)>;
// For tools that need the scope itself (the spray can fills a brush volume, not its points).
using ScopedRunFn = std::function<absl::StatusOr<Edit>(const ToolParams&, const PointView&,
                                                       const ToolScope&, const Interrupter*)>;

struct ToolDef {
  ToolInfo info;
  CheckFn check;  // parses and validates the parameters
  RunFn run;
  ScopedRunFn run_scoped = nullptr;  // used instead of `run` when set
};

constexpr char kScopeKey[] = "scope";
constexpr char kBrushKey[] = "brush";

absl::Status BadValue(const std::string& tool, const std::string& key, const std::string& value,
                      std::string_view accepted) {
  return absl::InvalidArgumentError(absl::StrCat(tool, ": ", key, "='", value, "' is invalid; ",
                                                 key, " must be ", AbslView(accepted)));
}

// Adds the tool name to a Validate() message ("k must be in ..." -> "normals: k must ...").
absl::Status Prefixed(const std::string& tool, const absl::Status& status) {
  if (status.ok()) return status;
  return absl::Status(status.code(), absl::StrCat(tool, ": ", status.message()));
}

absl::Status ParseInt(const std::string& tool, const ToolParams& params, const std::string& key,
                      int lo, int hi, int* out) {
  auto it = params.find(key);
  if (it == params.end()) return absl::OkStatus();
  int value = 0;
  const std::string accepted = absl::StrCat("an integer in [", lo, ", ", hi, "]");
  if (!absl::SimpleAtoi(it->second, &value) || value < lo || value > hi) {
    return BadValue(tool, key, it->second, accepted);
  }
  *out = value;
  return absl::OkStatus();
}

absl::Status ParseFloat(const std::string& tool, const ToolParams& params, const std::string& key,
                        std::string_view accepted, float* out) {
  auto it = params.find(key);
  if (it == params.end()) return absl::OkStatus();
  float value = 0;
  if (!absl::SimpleAtof(it->second, &value) || !std::isfinite(value)) {
    return BadValue(tool, key, it->second, accepted);
  }
  *out = value;
  return absl::OkStatus();
}

absl::Status ParseVector(const std::string& tool, const ToolParams& params, const std::string& key,
                         std::optional<Eigen::Vector3d>* out) {
  auto it = params.find(key);
  if (it == params.end()) return absl::OkStatus();
  std::vector<std::string> parts = absl::StrSplit(it->second, ',');
  constexpr std::string_view kAccepted = "three finite numbers x,y,z (world coordinates)";
  if (parts.size() != 3) return BadValue(tool, key, it->second, kAccepted);
  Eigen::Vector3d v;
  for (int i = 0; i < 3; ++i) {
    if (!absl::SimpleAtod(parts[i], &v[i]) || !std::isfinite(v[i])) {
      return BadValue(tool, key, it->second, kAccepted);
    }
  }
  *out = v;
  return absl::OkStatus();
}

absl::Status CheckKeys(const ToolInfo& info, const ToolParams& params) {
  std::vector<std::string> names;
  for (const ParamInfo& p : info.params) names.push_back(p.name);
  for (const auto& [key, value] : params) {
    if (std::find(names.begin(), names.end(), key) == names.end()) {
      return absl::InvalidArgumentError(absl::StrCat(info.name, ": unknown parameter '", key,
                                                     "' (accepted: ", absl::StrJoin(names, ", "),
                                                     ")"));
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<NormalsToolOptions> ParseNormalsOptions(const ToolParams& params) {
  const std::string tool = "normals";
  NormalsToolOptions options;
  if (auto s = ParseInt(tool, params, "k", NormalsToolOptions::kMinK, NormalsToolOptions::kMaxK,
                        &options.k);
      !s.ok()) {
    return s;
  }
  if (auto s = ParseVector(tool, params, "viewpoint", &options.viewpoint); !s.ok()) return s;
  if (auto s = ParseInt(tool, params, "threads", 0, 1024, &options.threads); !s.ok()) return s;
  if (auto s = Validate(options); !s.ok()) return Prefixed(tool, s);
  return options;
}

absl::StatusOr<RadiiToolOptions> ParseRadiiOptions(const ToolParams& params) {
  const std::string tool = "radii";
  RadiiToolOptions options;
  if (auto s =
          ParseInt(tool, params, "k", RadiiToolOptions::kMinK, RadiiToolOptions::kMaxK, &options.k);
      !s.ok()) {
    return s;
  }
  const std::string scale_range =
      absl::StrCat("a number in (0, ", RadiiToolOptions::kMaxScale, "]");
  if (auto s = ParseFloat(tool, params, "scale", scale_range, &options.scale); !s.ok()) return s;
  if (options.scale <= 0.0f || options.scale > RadiiToolOptions::kMaxScale) {
    return BadValue(tool, "scale", params.at("scale"), scale_range);
  }
  if (auto s = ParseInt(tool, params, "threads", 0, 1024, &options.threads); !s.ok()) return s;
  if (auto s = Validate(options); !s.ok()) return Prefixed(tool, s);
  return options;
}

absl::Status ParseDouble(const std::string& tool, const ToolParams& params, const std::string& key,
                         std::string_view accepted, double* out) {
  auto it = params.find(key);
  if (it == params.end()) return absl::OkStatus();
  double value = 0;
  if (!absl::SimpleAtod(it->second, &value) || !std::isfinite(value)) {
    return BadValue(tool, key, it->second, accepted);
  }
  *out = value;
  return absl::OkStatus();
}

absl::StatusOr<OutlierOptions> ParseOutlierOptions(const ToolParams& params) {
  const std::string tool = "outliers";
  OutlierOptions options;
  if (auto s =
          ParseInt(tool, params, "k", OutlierOptions::kMinK, OutlierOptions::kMaxK, &options.k);
      !s.ok()) {
    return s;
  }
  if (auto s = ParseInt(tool, params, "skip", 0, OutlierOptions::kMaxSkip, &options.skip);
      !s.ok()) {
    return s;
  }
  OutlierCombination& c = options.combination;
  for (auto [key, field] : {std::pair<const char*, double*>{"w_plane", &c.w_plane},
                            {"w_miniball", &c.w_miniball},
                            {"w_reciprocity", &c.w_reciprocity},
                            {"w_statistical", &c.w_statistical}}) {
    if (auto s = ParseDouble(tool, params, key, "a finite number >= 0", field); !s.ok()) return s;
  }
  if (auto it = params.find("plane_scale"); it != params.end()) {
    if (!ParseOutlierPlaneScale(it->second, &options.plane_scale)) {
      return BadValue(tool, "plane_scale", it->second,
                      "local (paper eq. 3), neighbourhood or consensus");
    }
  }
  if (auto it = params.find("mode"); it != params.end()) {
    if (!ParseOutlierCombineMode(it->second, &c.mode)) {
      return BadValue(tool, "mode", it->second, "linear (paper eq. 6) or max");
    }
  }
  for (auto [key, field] :
       {std::pair<const char*, std::optional<double>*>{"threshold", &options.threshold},
        {"percent", &options.percent}}) {
    if (params.count(key) == 0) continue;
    double value = 0;
    if (auto s = ParseDouble(tool, params, key, "a finite number", &value); !s.ok()) return s;
    *field = value;
  }
  if (auto s = ParseInt(tool, params, "threads", 0, 1024, &options.threads); !s.ok()) return s;
  if (auto s = Validate(options); !s.ok()) return Prefixed(tool, s);
  return options;
}

// The MLS keys shared by smooth, relax and spray: degree, h, h_scale and (unless the tool
// uses `k` for something else) k.
absl::Status ParseMlsParams(const std::string& tool, const ToolParams& params, bool with_k,
                            MlsOptions* mls) {
  if (auto s = ParseInt(tool, params, "degree", 1, 2, &mls->degree); !s.ok()) return s;
  int shrink = mls->shrink ? 1 : 0;
  if (auto s = ParseInt(tool, params, "shrink", 0, 1, &shrink); !s.ok()) return s;
  mls->shrink = shrink != 0;
  if (auto s = ParseDouble(tool, params, "h", "a finite number >= 0 (0 = adaptive)", &mls->h);
      !s.ok()) {
    return s;
  }
  if (auto s = ParseDouble(tool, params, "h_scale", "a number in (0, 100]", &mls->h_scale);
      !s.ok()) {
    return s;
  }
  if (!with_k) return absl::OkStatus();
  return ParseInt(tool, params, "k", MlsOptions::kMinK, MlsOptions::kMaxK, &mls->k);
}

absl::StatusOr<SmoothOptions> ParseSmoothOptions(const ToolParams& params) {
  const std::string tool = "smooth";
  SmoothOptions options;
  if (auto s = ParseDouble(tool, params, "alpha", "a number in [-2, 2]", &options.alpha); !s.ok()) {
    return s;
  }
  if (auto s =
          ParseDouble(tool, params, "border", "a finite distance >= 0 (0 = off)", &options.border);
      !s.ok()) {
    return s;
  }
  if (auto s = ParseMlsParams(tool, params, /*with_k=*/true, &options.mls); !s.ok()) return s;
  if (auto s = ParseDouble(tool, params, "cutoff", "a number in [1, 6]", &options.mls.cutoff);
      !s.ok()) {
    return s;
  }
  if (auto s = ParseInt(tool, params, "threads", 0, 1024, &options.threads); !s.ok()) return s;
  if (auto s = Validate(options); !s.ok()) return Prefixed(tool, s);
  return options;
}

absl::StatusOr<RelaxOptions> ParseRelaxOptions(const ToolParams& params) {
  const std::string tool = "relax";
  RelaxOptions options;
  if (auto s = ParseInt(tool, params, "iterations", 1, RelaxOptions::kMaxIterations,
                        &options.iterations);
      !s.ok()) {
    return s;
  }
  if (auto s = ParseDouble(tool, params, "radius", "a finite number >= 0 (0 = from the spacing)",
                           &options.radius);
      !s.ok()) {
    return s;
  }
  if (auto s =
          ParseDouble(tool, params, "radius_factor", "a number in (0, 10]", &options.radius_factor);
      !s.ok()) {
    return s;
  }
  if (auto s =
          ParseDouble(tool, params, "radius_start", "a number in [1, 3]", &options.radius_start);
      !s.ok()) {
    return s;
  }
  if (auto s = ParseDouble(tool, params, "step", "a number in (0, 0.5]", &options.step); !s.ok()) {
    return s;
  }
  if (auto s = ParseInt(tool, params, "fixed_k", 1, RelaxOptions::kMaxFixedK, &options.fixed_k);
      !s.ok()) {
    return s;
  }
  if (auto s = ParseInt(tool, params, "attribute_k", 1, RelaxOptions::kMaxAttributeK,
                        &options.attribute_k);
      !s.ok()) {
    return s;
  }
  if (auto s = ParseMlsParams(tool, params, /*with_k=*/true, &options.mls); !s.ok()) return s;
  if (auto s = ParseInt(tool, params, "threads", 0, 1024, &options.threads); !s.ok()) return s;
  if (auto s = Validate(options); !s.ok()) return Prefixed(tool, s);
  return options;
}

absl::StatusOr<SprayOptions> ParseSprayOptions(const ToolParams& params) {
  const std::string tool = "spray";
  SprayOptions options;
  if (auto s = ParseInt(tool, params, "count", 1, SprayOptions::kMaxCount, &options.count);
      !s.ok()) {
    return s;
  }
  if (auto s = ParseInt(tool, params, "k", SprayOptions::kMinK, SprayOptions::kMaxK, &options.k);
      !s.ok()) {
    return s;
  }
  if (auto it = params.find("seed"); it != params.end()) {
    if (!absl::SimpleAtoi(it->second, &options.seed)) {
      return BadValue(tool, "seed", it->second, "an integer in [0, 2^64) (0 = from the input)");
    }
  }
  if (auto it = params.find("test"); it != params.end()) {
    if (!ParseSprayCoverageTest(it->second, &options.test)) {
      return BadValue(tool, "test", it->second, "guarded or mean (paper eq. 8 alone)");
    }
  }
  if (auto s = ParseMlsParams(tool, params, /*with_k=*/false, &options.mls); !s.ok()) return s;
  if (auto s = ParseInt(tool, params, "threads", 0, 1024, &options.threads); !s.ok()) return s;
  if (auto s = Validate(options); !s.ok()) return Prefixed(tool, s);
  return options;
}

std::vector<ParamInfo> ScopeParams() {
  return {
      {kScopeKey, "all", "where the tool applies: all, brush or selection"},
      {kBrushKey, "",
       "brush volume box|ellipsoid:cx,cy,cz,hx,hy,hz[,qw,qx,qy,qz] (world units); implies "
       "scope=brush"},
  };
}

std::vector<ParamInfo> WithScope(std::vector<ParamInfo> params) {
  for (ParamInfo& p : ScopeParams()) params.push_back(std::move(p));
  return params;
}

const std::vector<ToolDef>& Tools() {
  static const std::vector<ToolDef>* const tools = [] {
    auto* defs = new std::vector<ToolDef>();
    defs->push_back(
        ToolDef{ToolInfo{"erase", "removes every point of the scope (paper 5.2)", WithScope({})},
                [](const ToolParams&) { return absl::OkStatus(); },
                [](const ToolParams&, const PointView& view, std::span<const Slot> slots,
                   const Interrupter* interrupter) {
                  return ErasePoints(view, slots, EraseOptions{}, interrupter);
                }});
    defs->push_back(ToolDef{
        ToolInfo{"normals",
                 "re-estimates normals by PCA of the k nearest neighbours (paper 4.2); adds the "
                 "normal column when missing",
                 WithScope({
                     {"k", "16", "neighbours per fit, 3..256"},
                     {"viewpoint", "", "x,y,z (world): orient normals towards this point"},
                     {"threads", "0", "worker threads, 0 = all cores"},
                 })},
        [](const ToolParams& params) { return ParseNormalsOptions(params).status(); },
        [](const ToolParams& params, const PointView& view, std::span<const Slot> slots,
           const Interrupter* interrupter) -> absl::StatusOr<Edit> {
          absl::StatusOr<NormalsToolOptions> options = ParseNormalsOptions(params);
          if (!options.ok()) return options.status();
          return RecomputeNormals(view, slots, *options, interrupter);
        }});
    defs->push_back(ToolDef{
        ToolInfo{"radii",
                 "re-estimates splat radii from the spacing of the k nearest neighbours (paper "
                 "5.6); adds the radius column when missing",
                 WithScope({
                     {"k", "8", "neighbours, 1..256"},
                     {"scale", "1", "factor on the spacing-derived radius, (0, 100]"},
                     {"threads", "0", "worker threads, 0 = all cores"},
                 })},
        [](const ToolParams& params) { return ParseRadiiOptions(params).status(); },
        [](const ToolParams& params, const PointView& view, std::span<const Slot> slots,
           const Interrupter* interrupter) -> absl::StatusOr<Edit> {
          absl::StatusOr<RadiiToolOptions> options = ParseRadiiOptions(params);
          if (!options.ok()) return options.status();
          return RecomputeSplatRadii(view, slots, *options, interrupter);
        }});
    defs->push_back(ToolDef{
        ToolInfo{"outliers",
                 "removes outliers scored by plane fit, miniball, kNN reciprocity and a "
                 "spacing statistic (paper 5.3)",
                 WithScope({
                     {"k", "16", "neighbours per point, 3..256"},
                     {"skip", "0", "cluster skip l: ignore the l nearest neighbours, 0..256"},
                     {"plane_scale", "consensus",
                      "plane-fit distance and noise scale: local (paper eq. 3), "
                      "neighbourhood or consensus"},
                     {"w_plane", "1", "weight of the plane-fit criterion, >= 0"},
                     {"w_miniball", "1", "weight of the miniball criterion, >= 0"},
                     {"w_reciprocity", "0.9", "weight of the reciprocity criterion, >= 0"},
                     {"w_statistical", "1", "weight of the spacing statistic, >= 0"},
                     {"mode", "max", "combination: linear (paper eq. 6) or max"},
                     {"threshold", "0.85", "remove combined scores above this, [0, 1]"},
                     {"percent", "", "remove exactly this share of the scope, [0, 100]"},
                     {"threads", "0", "worker threads, 0 = all cores"},
                 })},
        [](const ToolParams& params) { return ParseOutlierOptions(params).status(); },
        [](const ToolParams& params, const PointView& view, std::span<const Slot> slots,
           const Interrupter* interrupter) -> absl::StatusOr<Edit> {
          absl::StatusOr<OutlierOptions> options = ParseOutlierOptions(params);
          if (!options.ok()) return options.status();
          return RemoveOutliers(view, slots, *options, interrupter);
        }});
    defs->push_back(ToolDef{
        ToolInfo{"smooth",
                 "MLS smoother: p = (1 - alpha) p + alpha p', p' the MLS projection (paper 5.4, "
                 "eq. 7); alpha < 0 enhances detail",
                 WithScope({
                     {"alpha", "1", "blend towards the MLS surface, [-2, 2]; < 0 enhances detail"},
                     {"degree", "2", "MLS polynomial degree, 1 or 2"},
                     {"shrink", "0",
                      "1 = degree 2 blended towards the plane where noise "
                      "hides the curvature"},
                     {"h", "0", "MLS Gaussian scale (world units); 0 = adaptive"},
                     {"h_scale", "2",
                      "adaptive h as a multiple of the k-neighbour spacing, "
                      "(0, 100]"},
                     {"k", "16", "MLS neighbours for the adaptive h, 3..256"},
                     {"cutoff", "2", "MLS support radius in units of h, [1, 6]"},
                     {"border", "0",
                      "attenuation distance D to the scope border (world "
                      "units); 0 = off"},
                     {"threads", "0", "worker threads, 0 = all cores"},
                 })},
        [](const ToolParams& params) { return ParseSmoothOptions(params).status(); },
        [](const ToolParams& params, const PointView& view, std::span<const Slot> slots,
           const Interrupter* interrupter) -> absl::StatusOr<Edit> {
          absl::StatusOr<SmoothOptions> options = ParseSmoothOptions(params);
          if (!options.ok()) return options.status();
          return SmoothMls(view, slots, *options, interrupter);
        }});
    defs->push_back(ToolDef{
        ToolInfo{"relax",
                 "evens out the point distribution by repulsion and MLS re-projection (paper "
                 "4.3, 5.5); non-selected neighbours repel but stay fixed",
                 WithScope({
                     {"iterations", "10",
                      "Euler steps, each followed by an MLS projection, "
                      "1..1000"},
                     {"radius", "0",
                      "repulsion radius r (world units); 0 = radius_factor x "
                      "the scope's spacing"},
                     {"radius_factor", "1.5", "r as a multiple of the spacing, (0, 10]"},
                     {"radius_start", "1.45",
                      "radius of the first iteration as a multiple of "
                      "r, shrinking to r at the last, [1, 3]"},
                     {"step", "0.1",
                      "force constant x time step, (0, 0.5]; a step moves a "
                      "point by at most r/4"},
                     {"fixed_k", "32", "n nearest neighbours searched for fixed points, 1..256"},
                     {"attribute_k", "4", "original points blended into attributes, 1..64"},
                     {"degree", "2", "MLS polynomial degree, 1 or 2"},
                     {"shrink", "0",
                      "1 = degree 2 blended towards the plane where noise "
                      "hides the curvature"},
                     {"h", "0", "MLS Gaussian scale (world units); 0 = adaptive"},
                     {"h_scale", "2", "adaptive h as a multiple of the k-neighbour spacing"},
                     {"k", "16", "MLS neighbours for the adaptive h, 3..256"},
                     {"threads", "0", "worker threads, 0 = all cores"},
                 })},
        [](const ToolParams& params) { return ParseRelaxOptions(params).status(); },
        [](const ToolParams& params, const PointView& view, std::span<const Slot> slots,
           const Interrupter* interrupter) -> absl::StatusOr<Edit> {
          absl::StatusOr<RelaxOptions> options = ParseRelaxOptions(params);
          if (!options.ok()) return options.status();
          return RelaxPoints(view, slots, *options, interrupter);
        }});
    defs->push_back(ToolDef{
        ToolInfo{"spray",
                 "MLS spray can: adds points inside the brush on the MLS surface where splat "
                 "coverage is low, r/d < 1 (paper 5.6); needs brush=",
                 WithScope({
                     {"count", "512", "random candidates per request, 1..65536"},
                     {"k", "8", "neighbours of the coverage test, 1..64"},
                     {"seed", "0", "candidate seed; 0 = derived from the brush and the set"},
                     {"test", "guarded",
                      "coverage test: guarded (eq. 8 and outside every neighbour's splat) or "
                      "mean (eq. 8 alone)"},
                     {"degree", "2", "MLS polynomial degree, 1 or 2"},
                     {"shrink", "0",
                      "1 = degree 2 blended towards the plane where noise "
                      "hides the curvature"},
                     {"h", "0", "MLS Gaussian scale (world units); 0 = adaptive"},
                     {"h_scale", "1", "adaptive h as a multiple of the k-neighbour spacing"},
                     {"threads", "0", "worker threads, 0 = all cores"},
                 })},
        [](const ToolParams& params) { return ParseSprayOptions(params).status(); }, nullptr,
        [](const ToolParams& params, const PointView& view, const ToolScope& scope,
           const Interrupter* interrupter) -> absl::StatusOr<Edit> {
          if (scope.kind != ToolScope::Kind::kBrush) {
            return absl::InvalidArgumentError(absl::StrCat(
                "spray: needs a brush (brush=box|ellipsoid:...): it adds points inside a "
                "volume, and scope=",
                ScopeKindName(scope.kind), " has none"));
          }
          absl::StatusOr<SprayOptions> options = ParseSprayOptions(params);
          if (!options.ok()) return options.status();
          return SprayPoints(view, scope.brush, *options, interrupter);
        }});
    return defs;
  }();
  return *tools;
}

const ToolDef* FindTool(std::string_view name) {
  for (const ToolDef& def : Tools()) {
    if (def.info.name == name) return &def;
  }
  return nullptr;
}

absl::Status UnknownTool(std::string_view name) {
  std::vector<std::string> names;
  for (const ToolDef& def : Tools()) names.push_back(def.info.name);
  return absl::InvalidArgumentError(absl::StrCat("unknown tool '", AbslView(name),
                                                 "' (tools: ", absl::StrJoin(names, ", "), ")"));
}

}  // namespace

const std::vector<ToolInfo>& ListTools() {
  static const std::vector<ToolInfo>* const infos = [] {
    auto* out = new std::vector<ToolInfo>();
    for (const ToolDef& def : Tools()) out->push_back(def.info);
    return out;
  }();
  return *infos;
}

absl::StatusOr<ToolRequest> MakeToolRequest(std::string tool, ToolParams params) {
  const ToolDef* def = FindTool(tool);
  if (def == nullptr) return UnknownTool(tool);
  if (auto s = CheckKeys(def->info, params); !s.ok()) return s;

  ToolRequest request;
  request.tool = std::move(tool);
  std::optional<ToolScope::Kind> kind;
  if (auto it = params.find(kScopeKey); it != params.end()) {
    if (it->second == "all") {
      kind = ToolScope::Kind::kAll;
    } else if (it->second == "brush") {
      kind = ToolScope::Kind::kBrush;
    } else if (it->second == "selection") {
      kind = ToolScope::Kind::kSelection;
    } else {
      return BadValue(request.tool, kScopeKey, it->second, "all, brush or selection");
    }
    params.erase(it);
  }
  if (auto it = params.find(kBrushKey); it != params.end()) {
    absl::StatusOr<Brush> brush = ParseBrush(it->second);
    if (!brush.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat(request.tool, ": brush: ", brush.status().message()));
    }
    if (kind.has_value() && *kind != ToolScope::Kind::kBrush) {
      return absl::InvalidArgumentError(
          absl::StrCat(request.tool, ": brush= given with scope=", ScopeKindName(*kind),
                       " (a brush implies scope=brush)"));
    }
    kind = ToolScope::Kind::kBrush;
    request.scope.brush = *brush;
    params.erase(it);
  } else if (kind == ToolScope::Kind::kBrush) {
    return absl::InvalidArgumentError(
        absl::StrCat(request.tool, ": scope=brush needs brush=box|ellipsoid:..."));
  }
  request.scope.kind = kind.value_or(ToolScope::Kind::kAll);
  if (auto s = def->check(params); !s.ok()) return s;
  request.params = std::move(params);
  return request;
}

absl::StatusOr<ToolRequest> ParseToolStep(std::string_view step) {
  std::vector<std::string> tokens =
      absl::StrSplit(AbslView(step), absl::ByAnyChar(" \t\r\n"), absl::SkipEmpty());
  if (tokens.empty()) return absl::InvalidArgumentError("empty tool step");
  std::string tool = tokens[0];
  if (FindTool(tool) == nullptr) return UnknownTool(tool);
  ToolParams params;
  for (std::size_t i = 1; i < tokens.size(); ++i) {
    const std::size_t eq = tokens[i].find('=');
    if (eq == std::string::npos || eq == 0) {
      return absl::InvalidArgumentError(
          absl::StrCat(tool, ": expected key=value, got '", tokens[i], "'"));
    }
    std::string key = tokens[i].substr(0, eq);
    std::string value = tokens[i].substr(eq + 1);
    if (params.contains(key)) {
      return absl::InvalidArgumentError(absl::StrCat(tool, ": parameter '", key, "' given twice"));
    }
    params.emplace(std::move(key), std::move(value));
  }
  return MakeToolRequest(std::move(tool), std::move(params));
}

absl::StatusOr<OutlierOptions> ParseOutlierParams(const ToolParams& params) {
  const ToolDef* def = FindTool("outliers");
  if (auto s = CheckKeys(def->info, params); !s.ok()) return s;
  if (params.contains(kScopeKey) || params.contains(kBrushKey)) {
    return absl::InvalidArgumentError(
        "outliers: scope keys belong in ToolRequest::scope (use MakeToolRequest)");
  }
  return ParseOutlierOptions(params);
}

absl::StatusOr<Edit> RunTool(const ToolRequest& request, const PointView& view,
                             const Interrupter* interrupter) {
  if (WasCancelled(interrupter))
    return absl::CancelledError(absl::StrCat(request.tool, " cancelled"));
  const ToolDef* def = FindTool(request.tool);
  if (def == nullptr) return UnknownTool(request.tool);
  if (auto s = CheckKeys(def->info, request.params); !s.ok()) return s;
  if (request.params.contains(kScopeKey) || request.params.contains(kBrushKey)) {
    return absl::InvalidArgumentError(absl::StrCat(
        request.tool, ": scope keys belong in ToolRequest::scope (use MakeToolRequest)"));
  }
  if (auto s = def->check(request.params); !s.ok()) return s;
  if (auto s = Validate(request.scope); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(request.tool, ": ", s.message()));
  }
  if (def->run_scoped) return def->run_scoped(request.params, view, request.scope, interrupter);
  const std::vector<Slot> slots = ResolveScope(view, request.scope);
  return def->run(request.params, view, slots, interrupter);
}

}  // namespace scanclean
