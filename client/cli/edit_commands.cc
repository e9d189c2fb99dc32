// The editing commands: select, undo and redo (docs/cli.md); `erase` is a registry tool.
#include <memory>
#include <string>

#include "client/cli/cli_context.h"
#include "server/core/brush.h"

namespace scanclean::cli {
namespace {

struct SelectArgs {
  std::string session;
  std::string add_brush;
  std::string subtract_brush;
  bool clear = false;
  bool invert = false;
};

// The one operation the flags ask for.
absl::StatusOr<SelectRequest> MakeSelectRequest(const SelectArgs& args) {
  const int ops = (args.add_brush.empty() ? 0 : 1) + (args.subtract_brush.empty() ? 0 : 1) +
                  (args.clear ? 1 : 0) + (args.invert ? 1 : 0);
  if (ops != 1) {
    return absl::InvalidArgumentError(
        "select: give exactly one of --add BRUSH, --subtract BRUSH, --clear, --invert");
  }
  SelectRequest request;
  if (!args.add_brush.empty() || !args.subtract_brush.empty()) {
    request.op = args.add_brush.empty() ? SelectRequest::Op::kSubtract : SelectRequest::Op::kAdd;
    absl::StatusOr<Brush> parsed =
        ParseBrush(args.add_brush.empty() ? args.subtract_brush : args.add_brush);
    if (!parsed.ok()) return parsed.status();
    request.brush = *parsed;
  } else {
    request.op = args.clear ? SelectRequest::Op::kClear : SelectRequest::Op::kInvert;
  }
  return request;
}

void AddSelect(CommandSet& commands) {
  auto args = std::make_shared<SelectArgs>();
  CLI::App* sub =
      commands.Add("select", "change the command line's selection", [args](Context& ctx) {
        absl::StatusOr<SelectRequest> request = MakeSelectRequest(*args);
        if (!request.ok()) return request.status();
        return WithBackend(
            ctx, [&](Backend& b) { return Print(ctx, b.Select(args->session, *request)); });
      });
  sub->add_option("session", args->session, "session id or name")->required();
  // --brush as every tool command spells it: the points inside are added.
  sub->add_option("--add,--brush", args->add_brush,
                  "add the points inside this brush (--brush: the same)");
  sub->add_option("--subtract", args->subtract_brush, "remove the points inside this brush");
  sub->add_flag("--clear", args->clear, "select nothing");
  sub->add_flag("--invert", args->invert, "select exactly the points that were not selected");
}

void AddUndoRedo(CommandSet& commands) {
  auto session = std::make_shared<std::string>();
  CLI::App* undo =
      commands.Add("undo", "undo the last edit (a new version)", [session](Context& ctx) {
        return WithBackend(ctx, [&](Backend& b) { return Print(ctx, b.Undo(*session)); });
      });
  undo->add_option("session", *session, "session id or name")->required();
  CLI::App* redo =
      commands.Add("redo", "redo the last undone edit (a new version)", [session](Context& ctx) {
        return WithBackend(ctx, [&](Backend& b) { return Print(ctx, b.Redo(*session)); });
      });
  redo->add_option("session", *session, "session id or name")->required();
}

}  // namespace

void AddEditCommands(CommandSet& commands) {
  AddSelect(commands);
  AddUndoRedo(commands);
}

}  // namespace scanclean::cli
