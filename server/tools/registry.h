// The explicit list of mutating tools and the parsing of "tool key=value ..." steps. Each tool
// declares its options, scope policy and run function in its own files (ToolDefinition,
// server/tools/tool_definition.h); the registry lists them, one line per tool, and is the one
// place where requests are parsed, checked against the tool's scope policy and run.
#ifndef SCANCLEAN_SERVER_TOOLS_REGISTRY_H_
#define SCANCLEAN_SERVER_TOOLS_REGISTRY_H_

#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/statusor.h"
#include "server/core/edit.h"
#include "server/core/interrupter.h"
#include "server/core/options.h"
#include "server/core/point_view.h"
#include "server/tools/scope.h"
#include "server/tools/tool_definition.h"

namespace scanclean {

struct ToolRequest {
  std::string tool;
  ToolParams params;  // tool parameters only: the scope keys are moved into `scope`
  ToolScope scope;
};

// A tool as ListTools describes it.
struct ToolInfo {
  std::string name;
  std::string summary;
  // The tool's options, then the scope keys `scope` and `brush` as its scope policy allows
  // them (ScopeOptions).
  std::vector<OptionInfo> params;
};

// Every tool, in a fixed order: "erase" (paper §5.2), "normals" (§4.2), "radii" (§5.6),
// "outliers" (§5.3), "smooth" (§5.4), "relax" (§4.3, §5.5), "spray" (§5.6).
const std::vector<ToolInfo>& ListTools();

// The registry entry of `name`, or null.
const ToolDefinition* FindTool(std::string_view name);

// Parses one step such as "erase brush=box:1,2,3,0.1,0.1,0.1", "normals k=16 viewpoint=0,0,0"
// or "erase scope=selection". Tokens are separated by white space; the first names the tool,
// the rest are key=value pairs. The keys `brush=<spec>` (see ParseBrush) and
// `scope=all|brush|selection` set the scope; a brush implies scope=brush; a step naming
// neither gets ToolScope::implicit. Unknown tools, unknown or repeated keys, values out of
// range and scopes the tool's policy refuses are InvalidArgument errors naming the tool, the
// key and the accepted values. Tool options are validated here, so a request that parses runs
// unless the session state makes it fail.
absl::StatusOr<ToolRequest> ParseToolStep(std::string_view step);
// The same for an already split request (`params` may contain `scope` and `brush`). `scope`,
// when given, is the scope the caller has from elsewhere (the wire's scope field); it must not
// come with scope keys in `params`.
absl::StatusOr<ToolRequest> MakeToolRequest(std::string tool, ToolParams params,
                                            std::optional<ToolScope> scope = std::nullopt);

// Every option of `tool` with the value a request with `params` (no scope keys) runs with,
// defaults filled in, as the parser reads them back; errors as MakeToolRequest.
absl::StatusOr<ToolParams> EffectiveToolParams(std::string_view tool, const ToolParams& params);

// Checks the request's scope against the tool's policy, resolves it over `view` and runs the
// tool, returning its Edit. Never touches a session. `outlier_scores`, when given, is the
// caller's cache of outlier criteria for the tools that score points; `info` (if given) tells
// whether scores were used and cached. A cancelled `interrupter` yields absl::CancelledError
// and no Edit.
absl::StatusOr<Edit> RunTool(const ToolRequest& request, const PointView& view,
                             const Interrupter* interrupter = nullptr,
                             OutlierScoreCache* outlier_scores = nullptr,
                             ToolRunInfo* info = nullptr);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_REGISTRY_H_
