#include "client/cli/output.h"

#include <cmath>
#include <cstdio>
#include <iostream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "client/cli/progress.h"

namespace scanclean::cli {

double RoundMs(double ms) { return std::round(ms * 1000.0) / 1000.0; }

std::string DumpLine(const nlohmann::json& object) {
  // Invalid UTF-8 (a file name, a message quoting bad input) is replaced, never thrown.
  return object.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

namespace {

nlohmann::json Vec(const Eigen::Vector3d& v) {
  return nlohmann::json::array({v.x(), v.y(), v.z()});
}

}  // namespace

void AddWriteReport(const WriteReport& report, nlohmann::json* out) {
  if (!report.format_detail.empty()) (*out)["format"] = report.format_detail;
  if (!report.las.has_value()) return;
  (*out)["las"] = {{"scale", Vec(report.las->scale)},
                   {"offset", Vec(report.las->offset)},
                   {"from_source", report.las->from_source},
                   {"merged_positions", report.las->merged_positions}};
}

std::string WriteReportHuman(const WriteReport& report) {
  if (!report.las.has_value()) return "";
  const LasQuantization& q = *report.las;
  return absl::StrFormat("; LAS scale %g %g %g, offset %.17g %.17g %.17g (%s)", q.scale.x(),
                         q.scale.y(), q.scale.z(), q.offset.x(), q.offset.y(), q.offset.z(),
                         q.from_source ? "from the source" : "chosen from extent and spacing");
}

std::vector<std::string> WriteWarnings(const std::string& file, const WriteReport& report) {
  std::vector<std::string> out;
  if (report.las.has_value() && report.las->merged_positions > 0) {
    out.push_back(absl::StrFormat(
        "%s: %d distinct positions share a LAS position with another at scale %g %g %g", file,
        report.las->merged_positions, report.las->scale.x(), report.las->scale.y(),
        report.las->scale.z()));
  }
  return out;
}

nlohmann::json StatsJson(const std::map<std::string, double>& stats) {
  nlohmann::json out = nlohmann::json::object();
  for (const auto& [key, value] : stats) {
    // Counts print as integers; measured values (spacing, radius) keep their fraction.
    if (std::isfinite(value) && value == std::floor(value) && std::abs(value) < 9.0e15) {
      out[key] = static_cast<std::int64_t>(value);
    } else {
      out[key] = value;
    }
  }
  return out;
}

nlohmann::json ToJson(const ImportResult& r) {
  nlohmann::json out = {{"session", r.session},
                        {"name", r.name},
                        {"points", r.points},
                        {"version", r.version},
                        {"dropped_invalid", r.dropped_invalid},
                        {"format", r.format},
                        {"ms", RoundMs(r.ms)}};
  if (!r.warnings.empty()) out["warnings"] = r.warnings;
  return out;
}

nlohmann::json ToJson(const ExportResult& r) {
  nlohmann::json out = {{"session", r.session}, {"file", r.file},   {"points", r.points},
                        {"version", r.version}, {"bytes", r.bytes}, {"ms", RoundMs(r.ms)}};
  AddWriteReport(r.report, &out);
  return out;
}

nlohmann::json ToJson(const std::vector<SessionEntry>& sessions) {
  nlohmann::json list = nlohmann::json::array();
  for (const SessionEntry& s : sessions) {
    nlohmann::json entry = {
        {"session", s.id}, {"name", s.name}, {"points", s.points}, {"version", s.version}};
    if (!s.damage.empty()) entry["damage"] = s.damage;
    list.push_back(std::move(entry));
  }
  return {{"sessions", list}};
}

nlohmann::json ToJson(const BackupResult& r) {
  return {{"backup", r.dir},
          {"files", r.files},
          {"bytes", r.bytes},
          {"skipped", r.skipped},
          {"ms", RoundMs(r.ms)}};
}

nlohmann::json ToJson(const InfoResult& r) {
  nlohmann::json attributes = nlohmann::json::array();
  for (const AttributeSpec& a : r.attributes) {
    attributes.push_back({{"name", a.name}, {"type", std::string(ScalarTypeName(a.type))}});
  }
  nlohmann::json bounds = nullptr;
  if (!r.bounds.isEmpty()) bounds = {{"min", Vec(r.bounds.min())}, {"max", Vec(r.bounds.max())}};
  return {{"session", r.id},
          {"name", r.name},
          {"points", r.points},
          {"version", r.version},
          {"bounds", bounds},
          {"attributes", attributes},
          {"has_normals", r.has_normals},
          {"has_colors", r.has_colors},
          {"has_radii", r.has_radii},
          {"undo_depth", r.undo_depth},
          {"redo_depth", r.redo_depth},
          {"selected", r.selected},
          {"ms", RoundMs(r.ms)}};
}

nlohmann::json ToJson(const EditResult& r) {
  nlohmann::json out = {{"session", r.session}, {"tool", r.tool},       {"version", r.version},
                        {"removed", r.removed}, {"changed", r.changed}, {"added", r.added},
                        {"points", r.points},   {"ms", RoundMs(r.ms)}};
  if (!r.stats.empty()) out["stats"] = StatsJson(r.stats);
  return out;
}

nlohmann::json ToJson(const SelectResult& r) {
  return {{"session", r.session},
          {"version", r.version},
          {"selected", r.selected},
          {"ms", RoundMs(r.ms)}};
}

nlohmann::json ToJson(const ClassifyResult& r) {
  nlohmann::json out = {{"session", r.session}, {"version", r.version},
                        {"points", r.points},   {"would_remove", r.would_remove},
                        {"cached", r.cached},   {"ms", RoundMs(r.ms)}};
  if (!r.file.empty()) {
    out["file"] = r.file;
    AddWriteReport(r.file_report, &out);
  }
  if (!r.stats.empty()) out["stats"] = r.stats;
  return out;
}

nlohmann::json ToolsToJson(const std::vector<ToolInfo>& tools) {
  nlohmann::json list = nlohmann::json::array();
  for (const ToolInfo& t : tools) {
    nlohmann::json params = nlohmann::json::array();
    for (const OptionInfo& p : t.params) {
      nlohmann::json param = {{"name", p.name},
                              {"type", std::string(OptionTypeName(p.type))},
                              {"default", p.default_value},
                              {"auto", p.auto_default},
                              {"required", p.required},
                              {"accepted", AcceptedValues(p)},
                              {"help", p.help}};
      if (p.min.has_value()) {
        param["min"] = *p.min;
        param["min_exclusive"] = p.min_exclusive;
      }
      if (p.max.has_value()) {
        param["max"] = *p.max;
        param["max_exclusive"] = p.max_exclusive;
      }
      if (!p.choices.empty()) param["choices"] = p.choices;
      if (!p.unit.empty()) param["unit"] = p.unit;
      params.push_back(std::move(param));
    }
    list.push_back({{"name", t.name}, {"summary", t.summary}, {"params", params}});
  }
  return {{"tools", list}};
}

std::string HumanLine(const ImportResult& r) {
  return absl::StrFormat(
      "imported %d points as session %s (%s), version %d%s (%.1f ms)", r.points, r.session, r.name,
      r.version,
      r.dropped_invalid > 0 ? absl::StrCat(", ", r.dropped_invalid, " invalid dropped") : "", r.ms);
}

std::string HumanLine(const ExportResult& r) {
  return absl::StrFormat("wrote %d points of version %d to %s (%d bytes, %.1f ms)%s", r.points,
                         r.version, r.file, r.bytes, r.ms, WriteReportHuman(r.report));
}

std::string HumanLine(const std::vector<SessionEntry>& sessions) {
  if (sessions.empty()) return "no sessions";
  std::vector<std::string> lines;
  for (const SessionEntry& s : sessions) {
    lines.push_back(
        absl::StrFormat("%s  %-24s %10d points  version %d", s.id, s.name, s.points, s.version));
    if (!s.damage.empty()) lines.back() += "  DAMAGED: " + s.damage;
  }
  return absl::StrJoin(lines, "\n");
}

std::string HumanLine(const BackupResult& r) {
  std::string line = absl::StrFormat("backed up %d files (%d bytes) to %s in %.0f ms", r.files,
                                     r.bytes, r.dir, r.ms);
  for (const std::string& s : r.skipped) line += "\nskipped damaged session " + s;
  return line;
}

std::string HumanLine(const InfoResult& r) {
  std::vector<std::string> lines;
  lines.push_back(
      absl::StrFormat("session %s (%s): %d points, version %d", r.id, r.name, r.points, r.version));
  if (!r.bounds.isEmpty()) {
    lines.push_back(absl::StrFormat("bounds  [%.6g, %.6g, %.6g] .. [%.6g, %.6g, %.6g]",
                                    r.bounds.min().x(), r.bounds.min().y(), r.bounds.min().z(),
                                    r.bounds.max().x(), r.bounds.max().y(), r.bounds.max().z()));
  }
  std::vector<std::string> columns;
  if (r.has_normals) columns.push_back("normals");
  if (r.has_colors) columns.push_back("colors");
  if (r.has_radii) columns.push_back("radii");
  for (const AttributeSpec& a : r.attributes) {
    columns.push_back(absl::StrCat(a.name, ":", std::string(ScalarTypeName(a.type))));
  }
  lines.push_back(
      absl::StrCat("columns ", columns.empty() ? "(positions only)" : absl::StrJoin(columns, " ")));
  lines.push_back(
      absl::StrFormat("undo %d, redo %d, selected %d", r.undo_depth, r.redo_depth, r.selected));
  return absl::StrJoin(lines, "\n");
}

std::string HumanLine(const EditResult& r) {
  std::string line =
      absl::StrFormat("%s: version %d, removed %d, changed %d, added %d, %d points (%.1f ms)",
                      r.tool, r.version, r.removed, r.changed, r.added, r.points, r.ms);
  for (const auto& [key, value] : r.stats) absl::StrAppend(&line, ", ", key, " ", value);
  return line;
}

std::string HumanLine(const SelectResult& r) {
  return absl::StrFormat("%d points selected at version %d (%.1f ms)", r.selected, r.version, r.ms);
}

std::string HumanLine(const ClassifyResult& r) {
  std::string line =
      absl::StrFormat("%d points scored at version %d, %d over the cut%s (%.1f ms)", r.points,
                      r.version, r.would_remove, r.cached ? ", cached scores" : "", r.ms);
  for (const auto& [key, value] : r.stats) absl::StrAppend(&line, ", ", key, " ", value);
  if (!r.file.empty()) absl::StrAppend(&line, " -> ", r.file, WriteReportHuman(r.file_report));
  return line;
}

namespace {

// "an integer in [3, 256], points", "..., required".
std::string AcceptedWithUnit(const OptionInfo& p) {
  std::string out = AcceptedValues(p);
  if (!p.unit.empty()) absl::StrAppend(&out, ", ", p.unit);
  if (p.required) absl::StrAppend(&out, ", required");
  return out;
}

std::string MarkdownCell(std::string_view text) {
  std::string out;
  for (char c : text) {
    if (c == '|') out += '\\';
    out += c;
  }
  return out;
}

}  // namespace

std::string ToolParamsHuman(const ToolInfo& tool) {
  std::vector<std::string> lines;
  for (const OptionInfo& p : tool.params) {
    lines.push_back(absl::StrFormat("    %s=%s  %s (%s)", p.name,
                                    p.default_value.empty() ? "-" : p.default_value, p.help,
                                    AcceptedWithUnit(p)));
  }
  return absl::StrJoin(lines, "\n");
}

std::string ToolsHuman(const std::vector<ToolInfo>& tools) {
  std::vector<std::string> lines;
  for (const ToolInfo& t : tools) {
    lines.push_back(absl::StrCat(t.name, " - ", t.summary));
    if (!t.params.empty()) lines.push_back(ToolParamsHuman(t));
  }
  return absl::StrJoin(lines, "\n");
}

std::string ToolParamsMarkdown(const ToolInfo& tool) {
  std::vector<std::string> lines = {"| key | default | accepted values | meaning |",
                                    "| --- | --- | --- | --- |"};
  for (const OptionInfo& p : tool.params) {
    std::string value = p.default_value;
    if (value.empty()) value = p.required ? "required" : "unset";
    lines.push_back(absl::StrCat("| `", p.name, "` | ", MarkdownCell(value), " | ",
                                 MarkdownCell(AcceptedWithUnit(p)), " | ", MarkdownCell(p.help),
                                 " |"));
  }
  return absl::StrJoin(lines, "\n");
}

void Printer::Result(const nlohmann::json& object, const std::string& human) const {
  Progress::EraseActive();
  if (json_) {
    std::cout << DumpLine(object) << std::endl;
  } else if (!quiet_) {
    std::cout << human << std::endl;
  }
}

int ExitCodeFor(const absl::Status& status) {
  return status.code() == absl::StatusCode::kInvalidArgument ? 2 : 1;
}

void Printer::Warning(const std::string& text) const {
  if (quiet_) return;
  Progress::EraseActive();
  std::cerr << "scanclean: warning: " << text << std::endl;
}

int Printer::Error(const absl::Status& status) const {
  Progress::EraseActive();
  const std::string code = absl::StatusCodeToString(status.code());
  const std::string message(status.message());
  if (json_) {
    std::cout << DumpLine({{"error", {{"code", code}, {"message", message}}}}) << std::endl;
  }
  std::cerr << "scanclean: " << code << ": " << message << std::endl;
  return ExitCodeFor(status);
}

}  // namespace scanclean::cli
