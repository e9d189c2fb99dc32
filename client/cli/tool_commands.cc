// The registry tools as commands (`erase`, `normals`, ... `spray`, each from its declaration),
// `apply SESSION TOOL` for any of them, `classify` (an outlier preview) and `tools`
// (docs/cli.md).
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "client/cli/cli_context.h"
#include "client/cli/progress.h"
#include "server/core/io/point_file.h"

namespace scanclean::cli {
namespace {

struct ToolArgs {
  std::string session;
  std::string tool;  // `apply` only
  std::vector<std::string> words;
  std::string brush;
  bool selection = false;
  std::string out;  // `classify --out`
  bool ascii = false;
};

// The request of `tool` from the key=value words and the scope flags.
absl::StatusOr<ToolRequest> MakeRequest(const std::string& tool, const ToolArgs& args) {
  absl::StatusOr<ToolParams> params = ParseParams(args.words);
  if (!params.ok()) return params.status();
  if (absl::Status s = AddScope(args.brush, args.selection, &*params); !s.ok()) return s;
  return MakeToolRequest(tool, *params);
}

absl::Status RunTool(Context& ctx, const std::string& tool, const ToolArgs& args) {
  absl::StatusOr<ToolRequest> request = MakeRequest(tool, args);
  if (!request.ok()) return request.status();
  return WithBackend(ctx, [&](Backend& b) {
    Progress progress(ctx.ShowProgress());
    return Print(ctx, b.ApplyTool(args.session, *request, progress.interrupter()));
  });
}

void AddScopeOptions(CLI::App* sub, ToolArgs& args) {
  sub->add_option("--brush", args.brush, "only inside this brush");
  sub->add_flag("--selection", args.selection, "only the selected points");
}

// Every registry tool is a command (`erase`, `normals`, ... `spray`); the parameters and their
// help come from the registry's declarations.
void AddNamedTools(CommandSet& commands) {
  for (const ToolInfo& info : ListTools()) {
    auto args = std::make_shared<ToolArgs>();
    const std::string tool = info.name;
    CLI::App* sub = commands.Add(tool, info.summary,
                                 [args, tool](Context& ctx) { return RunTool(ctx, tool, *args); });
    sub->add_option("session", args->session, "session id or name")->required();
    sub->add_option("params", args->words, "tool parameters, key=value (below)");
    sub->add_option("--brush", args->brush, "only inside this brush (the same as brush=SPEC)");
    sub->add_flag("--selection", args->selection, "only the selected points (scope=selection)");
    sub->footer(absl::StrCat("Parameters (key=default  meaning (accepted values)):\n",
                             ToolParamsHuman(info)));
  }
}

void AddApply(CommandSet& commands) {
  auto args = std::make_shared<ToolArgs>();
  CLI::App* sub =
      commands.Add("apply", "run any registry tool on a session (see `scanclean tools`)",
                   [args](Context& ctx) { return RunTool(ctx, args->tool, *args); });
  sub->add_option("session", args->session, "session id or name")->required();
  sub->add_option("tool", args->tool, "tool name")->required();
  sub->add_option("params", args->words, "tool parameters, key=value");
  AddScopeOptions(sub, *args);
}

absl::Status RunClassify(Context& ctx, const ToolArgs& args) {
  absl::StatusOr<ToolRequest> request = MakeRequest("outliers", args);
  if (!request.ok()) return request.status();
  if (!args.out.empty()) {
    if (absl::Status s = CheckOutputPath(args.out); !s.ok()) return s;
  }
  return WithBackend(ctx, [&](Backend& b) -> absl::Status {
    Progress progress(ctx.ShowProgress());
    absl::StatusOr<ClassifyResult> result =
        b.Classify(args.session, *request, !args.out.empty(), progress.interrupter());
    if (result.ok() && !args.out.empty()) {
      WriteOptions options;
      options.binary = !args.ascii;
      if (absl::Status s = WritePointFile(result->scored, args.out, options, progress.interrupter(),
                                          &result->file_report);
          !s.ok()) {
        return s;
      }
      result->file = args.out;
      for (const std::string& warning : WriteWarnings(args.out, result->file_report)) {
        ctx.printer().Warning(warning);
      }
    }
    return Print(ctx, result);
  });
}

void AddClassify(CommandSet& commands) {
  auto args = std::make_shared<ToolArgs>();
  CLI::App* sub = commands.Add(
      "classify",
      "score outliers without removing them (key=value as for outliers); --out writes the "
      "scope's points with the scores",
      [args](Context& ctx) { return RunClassify(ctx, *args); });
  sub->add_option("session", args->session, "session id or name")->required();
  sub->add_option("params", args->words,
                  "outliers parameters, key=value (k skip w_* mode threshold|percent)");
  AddScopeOptions(sub, *args);
  sub->add_option("--out", args->out,
                  "write the scored points here (outlier_* attributes); the extension "
                  "picks the format");
  sub->add_flag("--ascii", args->ascii, "ascii PLY/PCD for --out");
}

void AddTools(CommandSet& commands) {
  auto markdown_tool = std::make_shared<std::string>();
  CLI::App* sub = commands.Add("tools", "list the tools and their parameters",
                               [markdown_tool](Context& ctx) -> absl::Status {
                                 std::vector<ToolInfo> tools = ListTools();
                                 if (RemoteBackend* remote = ctx.remote(); remote != nullptr) {
                                   absl::StatusOr<std::vector<ToolInfo>> listed = remote->Tools();
                                   if (!listed.ok()) return listed.status();
                                   tools = *std::move(listed);
                                 }
                                 if (markdown_tool->empty()) {
                                   ctx.printer().Result(ToolsToJson(tools), ToolsHuman(tools));
                                   return absl::OkStatus();
                                 }
                                 for (const ToolInfo& t : tools) {
                                   if (t.name != *markdown_tool) continue;
                                   std::cout << ToolParamsMarkdown(t) << std::endl;
                                   return absl::OkStatus();
                                 }
                                 return absl::InvalidArgumentError(absl::StrCat(
                                     "tools --markdown: unknown tool '", *markdown_tool, "'"));
                               });
  sub->add_option("--markdown", *markdown_tool,
                  "print the parameter table of TOOL as in docs/tools/*.md");
}

}  // namespace

void AddToolCommands(CommandSet& commands) {
  AddNamedTools(commands);
  AddApply(commands);
  AddClassify(commands);
  AddTools(commands);
}

}  // namespace scanclean::cli
