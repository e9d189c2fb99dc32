// A tool as the registry lists and runs it: name, summary, scope policy, its options (one
// OptionList, declared in the tool's own files) and its run function.
//
// A new tool, in its own server/tools/<tool>.{h,cc}:
//   1. `struct <Tool>Options` with in-line defaults and `const OptionList<<Tool>Options>&
//      <Tool>OptionList()` declaring every key once (server/core/options.h);
//      `Validate(const <Tool>Options&)` returns <Tool>OptionList().Validate(options);
//   2. `const ToolDefinition& <Tool>Tool()`:
//        static const auto* const tool = new ToolDefinition(
//            "name", "summary (paper section)", ScopePolicy::kAllByDefault, <Tool>OptionList(),
//            [](const ToolInput& in, const <Tool>Options& options) -> absl::StatusOr<Edit> {
//              return DoTheThing(in.view, ResolveScope(in.view, in.scope), options,
//                                in.interrupter);
//            });
//        return *tool;
//   3. one line in the list of server/tools/registry.cc.
// Parsing, ListTools, `scanclean tools`, `scanclean <tool> --help` and the docs table follow.
#ifndef SCANCLEAN_SERVER_TOOLS_TOOL_DEFINITION_H_
#define SCANCLEAN_SERVER_TOOLS_TOOL_DEFINITION_H_

#include <functional>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "server/core/edit.h"
#include "server/core/interrupter.h"
#include "server/core/options.h"
#include "server/core/point_view.h"
#include "server/tools/scope.h"

namespace scanclean {

class OutlierScoreCache;  // server/tools/outliers.h

// key=value parameters of one tool invocation.
using ToolParams = OptionValues;

// What a run reports beside its Edit.
struct ToolRunInfo {
  bool scored = false;         // per-point outlier scores decided the edit
  bool scores_cached = false;  // ... and came from the caller's cache (no neighbour search)
};

// What a tool runs on.
struct ToolInput {
  const PointView& view;
  const ToolScope& scope;  // valid and allowed by the tool's scope policy
  const Interrupter* interrupter = nullptr;
  // The caller's cache of outlier criteria that outlives the request (the session's, for the
  // calling client), or null: tools that score points may take their scores from it.
  OutlierScoreCache* outlier_scores = nullptr;
  ToolRunInfo* info = nullptr;  // never null when the registry runs the tool
};

class ToolDefinition {
 public:
  template <typename Options>
  using RunFn = std::function<absl::StatusOr<Edit>(const ToolInput&, const Options&)>;

  // `options` must outlive the definition (a function-local static).
  template <typename Options>
  ToolDefinition(std::string name, std::string summary, ScopePolicy scope_policy,
                 const OptionList<Options>& options, std::type_identity_t<RunFn<Options>> run);

  const std::string& name() const { return name_; }
  const std::string& summary() const { return summary_; }
  ScopePolicy scope_policy() const { return scope_policy_; }
  // The tool's options as listed, defaults included; the scope keys are not among them.
  const std::vector<OptionInfo>& options() const { return options_; }
  bool HasOption(std::string_view key) const {
    for (const OptionInfo& o : options_) {
      if (o.name == key) return true;
    }
    return false;
  }

  // Every option with the value a request with `params` (no scope keys) runs with; errors as
  // OptionList::Parse (naming the tool, the key and the accepted values).
  absl::StatusOr<ToolParams> Effective(const ToolParams& params) const {
    return effective_(params);
  }
  // Parses `params` and runs the tool.
  absl::StatusOr<Edit> Run(const ToolParams& params, const ToolInput& input) const {
    return run_(params, input);
  }

 private:
  std::string name_;
  std::string summary_;
  ScopePolicy scope_policy_;
  std::vector<OptionInfo> options_;
  std::function<absl::StatusOr<ToolParams>(const ToolParams&)> effective_;
  std::function<absl::StatusOr<Edit>(const ToolParams&, const ToolInput&)> run_;
};

template <typename Options>
ToolDefinition::ToolDefinition(std::string name, std::string summary, ScopePolicy scope_policy,
                               const OptionList<Options>& options,
                               std::type_identity_t<RunFn<Options>> run)
    : name_(std::move(name)),
      summary_(std::move(summary)),
      scope_policy_(scope_policy),
      options_(options.Describe()) {
  const OptionList<Options>* list = &options;
  effective_ = [list, tool = name_](const ToolParams& params) -> absl::StatusOr<ToolParams> {
    absl::StatusOr<Options> parsed = list->Parse(params, tool);
    if (!parsed.ok()) return parsed.status();
    return list->Format(*parsed);
  };
  run_ = [list, tool = name_, run = std::move(run)](
             const ToolParams& params, const ToolInput& input) -> absl::StatusOr<Edit> {
    absl::StatusOr<Options> parsed = list->Parse(params, tool);
    if (!parsed.ok()) return parsed.status();
    return run(input, *parsed);
  };
}

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_TOOL_DEFINITION_H_
