#include "client/viewer/script.h"

#include <cmath>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"

namespace scanclean::viewer {

std::vector<ScriptLine> ParseScript(const std::string& script) {
  std::vector<ScriptLine> lines;
  int number = 0;
  for (absl::string_view raw : absl::StrSplit(script, '\n')) {
    ++number;
    const absl::string_view text = absl::StripAsciiWhitespace(raw);
    if (text.empty() || text.front() == '#') continue;
    ScriptLine line;
    line.number = number;
    line.text = std::string(text);
    line.words = absl::StrSplit(text, absl::ByAnyChar(" \t"), absl::SkipEmpty());
    lines.push_back(std::move(line));
  }
  return lines;
}

absl::StatusOr<std::map<std::string, std::string>> ParseParams(
    const std::vector<std::string>& words, std::size_t first) {
  std::map<std::string, std::string> params;
  for (std::size_t i = first; i < words.size(); ++i) {
    const std::size_t eq = words[i].find('=');
    if (eq == std::string::npos || eq == 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("parameter '", words[i], "': expected key=value"));
    }
    params[words[i].substr(0, eq)] = words[i].substr(eq + 1);
  }
  return params;
}

absl::StatusOr<Eigen::Vector3d> ParsePoint(const std::string& spec) {
  const std::vector<std::string> parts = absl::StrSplit(spec, ',');
  Eigen::Vector3d p;
  bool ok = parts.size() == 3;
  for (std::size_t i = 0; ok && i < 3; ++i) {
    ok = absl::SimpleAtod(parts[i], &p[static_cast<int>(i)]) &&
         std::isfinite(p[static_cast<int>(i)]);
  }
  if (!ok) {
    return absl::InvalidArgumentError(
        absl::StrCat("point '", spec, "': expected X,Y,Z with finite numbers"));
  }
  return p;
}

Eigen::Vector3d StrokeSpec::Center(int i) const {
  const double t = steps > 1 ? static_cast<double>(i) / (steps - 1) : 0.5;
  return from + t * (to - from);
}

absl::StatusOr<StrokeSpec> ParseStroke(const std::vector<std::string>& words) {
  const absl::Status usage = absl::InvalidArgumentError(
      "stroke: expected 'stroke TOOL [key=value...] from X,Y,Z to X,Y,Z steps N' with N in "
      "[1, 100000]");
  if (words.size() < 8 || words[0] != "stroke") return usage;
  const std::size_t n = words.size();
  if (words[n - 6] != "from" || words[n - 4] != "to" || words[n - 2] != "steps") return usage;
  StrokeSpec spec;
  spec.tool = words[1];
  std::vector<std::string> param_words(words.begin() + 2, words.end() - 6);
  absl::StatusOr<std::map<std::string, std::string>> params = ParseParams(param_words, 0);
  if (!params.ok()) return params.status();
  spec.params = *std::move(params);
  absl::StatusOr<Eigen::Vector3d> from = ParsePoint(words[n - 5]);
  if (!from.ok()) return from.status();
  absl::StatusOr<Eigen::Vector3d> to = ParsePoint(words[n - 3]);
  if (!to.ok()) return to.status();
  spec.from = *from;
  spec.to = *to;
  if (!absl::SimpleAtoi(words[n - 1], &spec.steps) || spec.steps < 1 || spec.steps > 100000) {
    return usage;
  }
  return spec;
}

}  // namespace scanclean::viewer
