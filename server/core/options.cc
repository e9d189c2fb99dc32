#include "server/core/options.h"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "server/core/status_util.h"

namespace scanclean {

std::string_view OptionTypeName(OptionType type) {
  switch (type) {
    case OptionType::kInt:
      return "int";
    case OptionType::kReal:
      return "real";
    case OptionType::kBool:
      return "bool";
    case OptionType::kChoice:
      return "choice";
    case OptionType::kVector3:
      return "vector3";
    case OptionType::kSeed:
      return "seed";
    case OptionType::kBrush:
      return "brush";
  }
  return "?";
}

bool OptionRange::Contains(double value) const {
  if (!std::isfinite(value)) return false;
  if (min_open ? !(value > min) : !(value >= min)) return false;
  if (max_open ? !(value < max) : !(value <= max)) return false;
  return true;
}

std::string FormatOptionNumber(double value) {
  char buffer[64];
  // Plain decimals where they are short (1.45, 0.001, 65536), the shortest form otherwise;
  // either way the shortest digits that read back as the same double.
  const double magnitude = std::fabs(value);
  const bool fixed = magnitude == 0.0 || (magnitude >= 1e-6 && magnitude < 1e17);
  const auto result =
      fixed ? std::to_chars(buffer, buffer + sizeof(buffer), value, std::chars_format::fixed)
            : std::to_chars(buffer, buffer + sizeof(buffer), value);
  if (result.ec != std::errc()) return absl::StrCat(value);
  return std::string(buffer, result.ptr);
}

std::string RangeText(const OptionInfo& info) {
  const bool has_min = info.min.has_value();
  const bool has_max = info.max.has_value();
  if (has_min && has_max) {
    return absl::StrCat(info.min_exclusive ? "(" : "[", FormatOptionNumber(*info.min), ", ",
                        FormatOptionNumber(*info.max), info.max_exclusive ? ")" : "]");
  }
  if (has_min)
    return absl::StrCat(info.min_exclusive ? "> " : ">= ", FormatOptionNumber(*info.min));
  if (has_max)
    return absl::StrCat(info.max_exclusive ? "< " : "<= ", FormatOptionNumber(*info.max));
  return "";
}

namespace {

// "a, b or c".
std::string Alternatives(const std::vector<std::string>& names) {
  if (names.empty()) return "";
  if (names.size() == 1) return names[0];
  std::vector<std::string> head(names.begin(), names.end() - 1);
  return absl::StrCat(absl::StrJoin(head, ", "), " or ", names.back());
}

// "an integer in [3, 256]", "a number >= 0", "a finite number".
std::string Numeric(const OptionInfo& info, std::string_view noun) {
  const std::string range = RangeText(info);
  if (range.empty()) return absl::StrCat("a finite ", AbslView(noun));
  const bool interval = info.min.has_value() && info.max.has_value();
  return absl::StrCat(noun == "integer" ? "an " : "a ", AbslView(noun), interval ? " in " : " ",
                      range);
}

}  // namespace

std::string AcceptedValues(const OptionInfo& info) {
  std::string out;
  switch (info.type) {
    case OptionType::kInt:
      out = Numeric(info, "integer");
      break;
    case OptionType::kReal:
      out = Numeric(info, "number");
      break;
    case OptionType::kBool:
      out = "0 or 1";
      break;
    case OptionType::kChoice:
      out = Alternatives(info.choices);
      break;
    case OptionType::kVector3:
      out = "three finite numbers x,y,z";
      break;
    case OptionType::kSeed:
      out = "an integer in [0, 2^64)";
      break;
    case OptionType::kBrush:
      out = "box|ellipsoid:cx,cy,cz,hx,hy,hz[,qw,qx,qy,qz]";
      break;
  }
  if (info.auto_default) absl::StrAppend(&out, " or auto");
  return out;
}

namespace options_internal {

bool ParseInteger(std::string_view text, std::int64_t* value) {
  return absl::SimpleAtoi(AbslView(text), value);
}

bool ParseUnsigned(std::string_view text, std::uint64_t* value) {
  return absl::SimpleAtoi(AbslView(text), value);
}

bool ParseNumber(std::string_view text, double* value) {
  return absl::SimpleAtod(AbslView(text), value) && std::isfinite(*value);
}

bool ParseVector(std::string_view text, Eigen::Vector3d* value) {
  std::vector<absl::string_view> parts = absl::StrSplit(AbslView(text), ',');
  if (parts.size() != 3) return false;
  for (int i = 0; i < 3; ++i) {
    if (!absl::SimpleAtod(parts[i], &(*value)[i]) || !std::isfinite((*value)[i])) return false;
  }
  return true;
}

std::string FormatVector(const Eigen::Vector3d& value) {
  return absl::StrCat(FormatOptionNumber(value.x()), ",", FormatOptionNumber(value.y()), ",",
                      FormatOptionNumber(value.z()));
}

OptionInfo MakeInfo(std::string name, OptionType type, const OptionRange& range, std::string help) {
  OptionInfo info;
  info.name = std::move(name);
  info.type = type;
  info.help = std::move(help);
  if (std::isfinite(range.min)) {
    info.min = range.min;
    info.min_exclusive = range.min_open;
  }
  if (std::isfinite(range.max)) {
    info.max = range.max;
    info.max_exclusive = range.max_open;
  }
  return info;
}

absl::Status BadValue(std::string_view owner, std::string_view key, std::string_view value,
                      const OptionInfo& info) {
  return absl::InvalidArgumentError(absl::StrCat(AbslView(owner), ": ", AbslView(key), "='",
                                                 AbslView(value), "' is invalid; ", AbslView(key),
                                                 " must be ", AcceptedValues(info)));
}

absl::Status OutOfRange(std::string_view path, const OptionInfo& info, std::string_view value) {
  return absl::InvalidArgumentError(
      absl::StrCat(AbslView(path), " must be ", AcceptedValues(info), ", got ", AbslView(value)));
}

absl::Status UnknownKey(std::string_view owner, std::string_view key,
                        const std::vector<std::string>& keys) {
  return absl::InvalidArgumentError(
      absl::StrCat(AbslView(owner), ": unknown parameter '", AbslView(key),
                   "' (accepted: ", keys.empty() ? "none" : absl::StrJoin(keys, ", "), ")"));
}

absl::Status Prefixed(std::string_view owner, const absl::Status& status) {
  if (status.ok() || owner.empty()) return status;
  return absl::Status(status.code(), absl::StrCat(AbslView(owner), ": ", status.message()));
}

void DeclarationError(std::string_view what, std::string_view key) {
  std::fprintf(stderr, "option declaration error: %.*s: '%.*s'\n", static_cast<int>(what.size()),
               what.data(), static_cast<int>(key.size()), key.data());
  std::abort();
}

}  // namespace options_internal
}  // namespace scanclean
