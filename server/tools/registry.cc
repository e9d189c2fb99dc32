#include "server/tools/registry.h"

#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "server/core/status_util.h"
#include "server/tools/eraser.h"
#include "server/tools/fill_holes.h"
#include "server/tools/normals_tool.h"
#include "server/tools/outliers.h"
#include "server/tools/radii_tool.h"
#include "server/tools/relax.h"
#include "server/tools/smoother.h"
#include "server/tools/spray.h"

namespace scanclean {
namespace {

// The registry: one line per tool, in the order ListTools reports them.
const std::vector<const ToolDefinition*>& Tools() {
  static const auto* const tools = new std::vector<const ToolDefinition*>{
      &EraseTool(),      // paper §5.2
      &NormalsTool(),    // §4.2
      &RadiiTool(),      // §5.6
      &OutliersTool(),   // §5.3
      &SmoothTool(),     // §5.4
      &RelaxTool(),      // §4.3, §5.5
      &SprayTool(),      // §5.6
      &FillHolesTool(),  // §5.7
  };
  return *tools;
}

absl::Status UnknownTool(std::string_view name) {
  std::vector<std::string> names;
  for (const ToolDefinition* def : Tools()) names.push_back(def->name());
  return absl::InvalidArgumentError(absl::StrCat("unknown tool '", AbslView(name),
                                                 "' (tools: ", absl::StrJoin(names, ", "), ")"));
}

// Unknown keys: the tool's options and the scope keys are accepted.
absl::Status CheckKeys(const ToolDefinition& def, const ToolParams& params) {
  for (const auto& [key, value] : params) {
    if (def.HasOption(key) || IsScopeKey(key)) continue;
    std::vector<std::string> names;
    for (const OptionInfo& o : def.options()) names.push_back(o.name);
    for (const OptionInfo& o : ScopeOptions(def.scope_policy())) names.push_back(o.name);
    return absl::InvalidArgumentError(absl::StrCat(def.name(), ": unknown parameter '", key,
                                                   "' (accepted: ", absl::StrJoin(names, ", "),
                                                   ")"));
  }
  return absl::OkStatus();
}

absl::Status ScopeKeysGiven(const ToolRequest& request) {
  for (const auto& [key, value] : request.params) {
    if (IsScopeKey(key)) {
      return absl::InvalidArgumentError(absl::StrCat(
          request.tool, ": scope keys belong in ToolRequest::scope (use MakeToolRequest)"));
    }
  }
  return absl::OkStatus();
}

}  // namespace

const std::vector<ToolInfo>& ListTools() {
  static const std::vector<ToolInfo>* const infos = [] {
    auto* out = new std::vector<ToolInfo>();
    for (const ToolDefinition* def : Tools()) {
      ToolInfo info{def->name(), def->summary(), def->options()};
      for (OptionInfo& o : ScopeOptions(def->scope_policy())) info.params.push_back(std::move(o));
      out->push_back(std::move(info));
    }
    return out;
  }();
  return *infos;
}

const ToolDefinition* FindTool(std::string_view name) {
  for (const ToolDefinition* def : Tools()) {
    if (def->name() == name) return def;
  }
  return nullptr;
}

absl::StatusOr<ToolRequest> MakeToolRequest(std::string tool, ToolParams params,
                                            std::optional<ToolScope> scope) {
  const ToolDefinition* def = FindTool(tool);
  if (def == nullptr) return UnknownTool(tool);
  if (auto s = CheckKeys(*def, params); !s.ok()) return s;
  absl::StatusOr<std::optional<ToolScope>> named = TakeScopeOptions(tool, &params);
  if (!named.ok()) return named.status();
  if (scope.has_value() && named->has_value()) {
    return absl::InvalidArgumentError(
        absl::StrCat(tool, ": scope given both as the scope field and as a scope/brush parameter"));
  }
  ToolRequest request;
  request.tool = std::move(tool);
  if (scope.has_value()) {
    request.scope = *scope;
  } else if (named->has_value()) {
    request.scope = **named;
  } else {
    request.scope.implicit = true;
  }
  if (auto s = CheckScopePolicy(request.tool, def->scope_policy(), request.scope); !s.ok()) {
    return s;
  }
  if (auto s = def->Effective(params).status(); !s.ok()) return s;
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

absl::StatusOr<ToolParams> EffectiveToolParams(std::string_view tool, const ToolParams& params) {
  const ToolDefinition* def = FindTool(tool);
  if (def == nullptr) return UnknownTool(tool);
  if (auto s = CheckKeys(*def, params); !s.ok()) return s;
  return def->Effective(params);
}

absl::StatusOr<Edit> RunTool(const ToolRequest& request, const PointView& view,
                             const Interrupter* interrupter, OutlierScoreCache* outlier_scores,
                             ToolRunInfo* info) {
  ToolRunInfo local_info;
  ToolRunInfo& run_info = info != nullptr ? *info : local_info;
  run_info = ToolRunInfo{};
  if (WasCancelled(interrupter)) {
    return absl::CancelledError(absl::StrCat(request.tool, " cancelled"));
  }
  const ToolDefinition* def = FindTool(request.tool);
  if (def == nullptr) return UnknownTool(request.tool);
  if (auto s = CheckKeys(*def, request.params); !s.ok()) return s;
  if (auto s = ScopeKeysGiven(request); !s.ok()) return s;
  if (auto s = Validate(request.scope); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(request.tool, ": ", s.message()));
  }
  if (auto s = CheckScopePolicy(request.tool, def->scope_policy(), request.scope); !s.ok()) {
    return s;
  }
  const ToolInput input{.view = view,
                        .scope = request.scope,
                        .interrupter = interrupter,
                        .outlier_scores = outlier_scores,
                        .info = &run_info};
  return def->Run(request.params, input);
}

}  // namespace scanclean
