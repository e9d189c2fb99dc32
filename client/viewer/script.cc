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

namespace {

// "A,B,..." with `dims` finite numbers.
absl::StatusOr<Eigen::VectorXd> ParseNumbers(const std::string& spec, int dims,
                                             const char* expected) {
  const std::vector<std::string> parts = absl::StrSplit(spec, ',');
  Eigen::VectorXd p(dims);
  bool ok = parts.size() == static_cast<std::size_t>(dims);
  for (int i = 0; ok && i < dims; ++i) {
    ok = absl::SimpleAtod(parts[static_cast<std::size_t>(i)], &p[i]) && std::isfinite(p[i]);
  }
  if (!ok) {
    return absl::InvalidArgumentError(
        absl::StrCat("point '", spec, "': expected ", expected, " with finite numbers"));
  }
  return p;
}

// "VERB NAME [key=value...] from A to B steps N" with A and B of `dims` numbers.
struct Segment {
  std::string name;
  std::map<std::string, std::string> params;
  Eigen::VectorXd from, to;
  int steps = 1;
};
absl::StatusOr<Segment> ParseSegment(const std::vector<std::string>& words, const char* verb,
                                     int dims, const char* point) {
  const absl::Status usage = absl::InvalidArgumentError(absl::StrCat(
      verb, ": expected '", verb, " ", dims == 3 ? "TOOL" : "ACTION", " [key=value...] from ",
      point, " to ", point, " steps N' with N in [1, 100000]"));
  if (words.size() < 8 || words[0] != verb) return usage;
  const std::size_t n = words.size();
  if (words[n - 6] != "from" || words[n - 4] != "to" || words[n - 2] != "steps") return usage;
  Segment seg;
  seg.name = words[1];
  std::vector<std::string> param_words(words.begin() + 2, words.end() - 6);
  absl::StatusOr<std::map<std::string, std::string>> params = ParseParams(param_words, 0);
  if (!params.ok()) return params.status();
  seg.params = *std::move(params);
  absl::StatusOr<Eigen::VectorXd> from = ParseNumbers(words[n - 5], dims, point);
  if (!from.ok()) return from.status();
  absl::StatusOr<Eigen::VectorXd> to = ParseNumbers(words[n - 3], dims, point);
  if (!to.ok()) return to.status();
  seg.from = *from;
  seg.to = *to;
  if (!absl::SimpleAtoi(words[n - 1], &seg.steps) || seg.steps < 1 || seg.steps > 100000) {
    return usage;
  }
  return seg;
}

// Step i of `steps` along [0, 1]: both ends included when steps > 1, the middle when 1.
double StepFraction(int i, int steps) {
  return steps > 1 ? static_cast<double>(i) / (steps - 1) : 0.5;
}

}  // namespace

absl::StatusOr<Eigen::Vector3d> ParsePoint(const std::string& spec) {
  absl::StatusOr<Eigen::VectorXd> p = ParseNumbers(spec, 3, "X,Y,Z");
  if (!p.ok()) return p.status();
  return Eigen::Vector3d(*p);
}

absl::StatusOr<Eigen::Vector2d> ParsePixel(const std::string& spec) {
  absl::StatusOr<Eigen::VectorXd> p = ParseNumbers(spec, 2, "X,Y");
  if (!p.ok()) return p.status();
  return Eigen::Vector2d(*p);
}

Eigen::Vector3d StrokeSpec::Center(int i) const {
  return from + StepFraction(i, steps) * (to - from);
}

absl::StatusOr<StrokeSpec> ParseStroke(const std::vector<std::string>& words) {
  absl::StatusOr<Segment> seg = ParseSegment(words, "stroke", 3, "X,Y,Z");
  if (!seg.ok()) return seg.status();
  StrokeSpec spec;
  spec.tool = seg->name;
  spec.params = std::move(seg->params);
  spec.from = seg->from;
  spec.to = seg->to;
  spec.steps = seg->steps;
  return spec;
}

Eigen::Vector2d DragSpec::Pointer(int i) const {
  return from + StepFraction(i, steps) * (to - from);
}

absl::StatusOr<DragSpec> ParseDrag(const std::vector<std::string>& words) {
  absl::StatusOr<Segment> seg = ParseSegment(words, "drag", 2, "X,Y");
  if (!seg.ok()) return seg.status();
  DragSpec spec;
  spec.action = seg->name;
  spec.params = std::move(seg->params);
  spec.from = seg->from;
  spec.to = seg->to;
  spec.steps = seg->steps;
  return spec;
}

}  // namespace scanclean::viewer
