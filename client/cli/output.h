// How command results are printed: one JSON object per line with --json, else a short line
// for people. Errors: {"error": {"code": "NOT_FOUND", "message": ...}} on stdout with --json,
// and the message on stderr always. Shared by every backend.
#ifndef SCANCLEAN_CLIENT_CLI_OUTPUT_H_
#define SCANCLEAN_CLIENT_CLI_OUTPUT_H_

#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "client/cli/backend.h"

namespace scanclean::cli {

nlohmann::json ToJson(const ImportResult& r);
nlohmann::json ToJson(const ExportResult& r);
nlohmann::json ToJson(const std::vector<SessionEntry>& sessions);
nlohmann::json ToJson(const BackupResult& r);
nlohmann::json ToJson(const InfoResult& r);
nlohmann::json ToJson(const EditResult& r);
nlohmann::json ToJson(const SelectResult& r);
nlohmann::json ToJson(const ClassifyResult& r);
nlohmann::json ToolsToJson(const std::vector<ToolInfo>& tools);

std::string HumanLine(const ImportResult& r);
std::string HumanLine(const ExportResult& r);
std::string HumanLine(const std::vector<SessionEntry>& sessions);
std::string HumanLine(const BackupResult& r);
std::string HumanLine(const InfoResult& r);
std::string HumanLine(const EditResult& r);
std::string HumanLine(const SelectResult& r);
std::string HumanLine(const ClassifyResult& r);
std::string ToolsHuman(const std::vector<ToolInfo>& tools);
// One line per parameter of `tool` ("    k=16  help (accepted values, unit)"), for `tools` and
// the footer of `scanclean TOOL --help`.
std::string ToolParamsHuman(const ToolInfo& tool);
// The parameter table of docs/tools/<tool>.md (`scanclean tools --markdown TOOL`).
std::string ToolParamsMarkdown(const ToolInfo& tool);

// "format" and "las" (scale, offset, from_source, merged_positions) of a written file.
void AddWriteReport(const WriteReport& report, nlohmann::json* out);
// The LAS part of a human line ("; LAS scale ..."), empty for other formats.
std::string WriteReportHuman(const WriteReport& report);
// Warnings about a written file (distinct positions merged by LAS quantisation).
std::vector<std::string> WriteWarnings(const std::string& file, const WriteReport& report);
// A tool's stats: integral values (counts) as JSON integers, others as numbers.
nlohmann::json StatsJson(const std::map<std::string, double>& stats);

// One line of JSON (invalid UTF-8 replaced).
std::string DumpLine(const nlohmann::json& object);

// Milliseconds rounded to microseconds, for stable-looking output.
double RoundMs(double ms);

class Printer {
 public:
  Printer(bool json, bool quiet) : json_(json), quiet_(quiet) {}
  bool json() const { return json_; }
  bool quiet() const { return quiet_; }

  // Prints `object` (with --json) or `human` (unless --quiet). A progress bar on stderr is
  // erased first.
  void Result(const nlohmann::json& object, const std::string& human) const;
  // "scanclean: warning: <text>" on stderr, unless --quiet.
  void Warning(const std::string& text) const;
  // Prints the error as described above; returns the process exit code (1, or 2 for
  // INVALID_ARGUMENT, which includes usage errors).
  int Error(const absl::Status& status) const;

 private:
  bool json_;
  bool quiet_;
};

// Exit code for a failed command.
int ExitCodeFor(const absl::Status& status);

}  // namespace scanclean::cli

#endif  // SCANCLEAN_CLIENT_CLI_OUTPUT_H_
