#include "client/cli/cli_context.h"

#include <cstdlib>

#include "absl/strings/str_cat.h"
#include "client/cli/embedded_backend.h"
#include "client/cli/progress.h"
#include "server/core/brush.h"

namespace scanclean::cli {

absl::StatusOr<Backend*> Context::backend() {
  if (backend_ == nullptr && !Server().empty()) {
    absl::StatusOr<std::unique_ptr<RemoteBackend>> remote =
        OpenRemoteBackend(Server(), flags_.remote);
    if (!remote.ok()) return remote.status();
    remote_ = remote->get();
    backend_ = *std::move(remote);
  }
  if (backend_ == nullptr) {
    absl::StatusOr<std::unique_ptr<Backend>> opened = OpenEmbeddedBackend(DataDir());
    if (!opened.ok()) return opened.status();
    backend_ = *std::move(opened);
  }
  return backend_.get();
}

RemoteBackend* Context::remote() {
  if (Server().empty()) return nullptr;
  if (!backend().ok()) return nullptr;
  return remote_;
}

std::string Context::Server() const {
  if (!flags_.server.empty()) return flags_.server;
  if (const char* env = std::getenv("SCANCLEAN_SERVER"); env != nullptr && *env != '\0') return env;
  return "";
}

std::string Context::DataDir() const {
  if (!flags_.data_dir.empty()) return flags_.data_dir;
  if (const char* env = std::getenv("SCANCLEAN_DATA_DIR"); env != nullptr && *env != '\0')
    return env;
  return "scanclean-data";
}

bool Context::ShowProgress() const {
  return !flags_.json && !flags_.quiet && Progress::StderrIsTerminal();
}

CLI::App* CommandSet::Add(const std::string& name, const std::string& help, Handler handler) {
  CLI::App* sub = app_->add_subcommand(name, help);
  commands_.emplace_back(sub, std::move(handler));
  return sub;
}

const Handler* CommandSet::Parsed() const {
  for (const auto& [sub, handler] : commands_) {
    if (sub->parsed()) return &handler;
  }
  return nullptr;
}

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

}  // namespace scanclean::cli
