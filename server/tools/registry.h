// The explicit list of mutating tools and the parsing of "tool key=value ..." steps.
#ifndef SCANCLEAN_SERVER_TOOLS_REGISTRY_H_
#define SCANCLEAN_SERVER_TOOLS_REGISTRY_H_

#include <map>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/statusor.h"
#include "server/core/edit.h"
#include "server/core/interrupter.h"
#include "server/core/point_view.h"
#include "server/tools/outliers.h"
#include "server/tools/scope.h"

namespace scanclean {

// key=value parameters of one tool invocation.
using ToolParams = std::map<std::string, std::string>;

struct ToolRequest {
  std::string tool;
  ToolParams params;  // tool parameters only: the scope keys are moved into `scope`
  ToolScope scope;
};

struct ParamInfo {
  std::string name;
  std::string default_value;
  std::string help;
};

struct ToolInfo {
  std::string name;
  std::string summary;
  std::vector<ParamInfo> params;  // includes the scope keys `scope` and `brush`
};

// Every tool, in a fixed order: "erase" (paper §5.2), "normals" (§4.2), "radii" (§5.6),
// "outliers" (§5.3), "smooth" (§5.4), "relax" (§4.3, §5.5), "spray" (§5.6).
const std::vector<ToolInfo>& ListTools();

// Parses one step such as "erase brush=box:1,2,3,0.1,0.1,0.1", "normals k=16 viewpoint=0,0,0"
// or "erase scope=selection". Tokens are separated by white space; the first names the tool,
// the rest are key=value pairs. The keys `brush=<spec>` (see ParseBrush) and
// `scope=all|brush|selection` set the scope; a brush implies scope=brush. Unknown tools,
// unknown or repeated keys and values out of range are InvalidArgument errors naming the tool,
// the key and the accepted values. Tool options are validated here, so a request that parses
// runs unless the session state makes it fail.
absl::StatusOr<ToolRequest> ParseToolStep(std::string_view step);
// The same for an already split request (`params` may contain `scope` and `brush`).
absl::StatusOr<ToolRequest> MakeToolRequest(std::string tool, ToolParams params);

// The options of the `outliers` tool from its parameters, checked as RunTool checks them
// (unknown keys, ranges, threshold with percent); scope keys are rejected (they belong in
// ToolRequest::scope). For callers that classify without removing (previews).
absl::StatusOr<OutlierOptions> ParseOutlierParams(const ToolParams& params);

// Resolves the request's scope over `view` and runs the tool, returning its Edit. Never
// touches a session. A cancelled `interrupter` yields absl::CancelledError and no Edit.
absl::StatusOr<Edit> RunTool(const ToolRequest& request, const PointView& view,
                             const Interrupter* interrupter = nullptr);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_REGISTRY_H_
