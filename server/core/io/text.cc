#include "server/core/io/text.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstring>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "server/core/status_util.h"

namespace scanclean::io_internal {
namespace {

// Iterates the lines of a buffer with their numbers and byte offsets.
class LineReader {
 public:
  explicit LineReader(std::span<const std::uint8_t> bytes)
      : p_(reinterpret_cast<const char*>(bytes.data())), end_(p_ + bytes.size()), begin_(p_) {}
  bool Next(std::string_view* line) {
    if (p_ >= end_) return false;
    ++line_no_;
    const char* nl = static_cast<const char*>(std::memchr(p_, '\n', end_ - p_));
    const char* stop = nl == nullptr ? end_ : nl;
    const char* trimmed = stop;
    if (trimmed > p_ && *(trimmed - 1) == '\r') --trimmed;
    *line = std::string_view(p_, trimmed - p_);
    p_ = nl == nullptr ? end_ : nl + 1;
    return true;
  }
  std::uint64_t line() const { return line_no_; }
  std::uint64_t offset() const { return p_ - begin_; }

 private:
  const char* p_;
  const char* end_;
  const char* begin_;
  std::uint64_t line_no_ = 0;
};

bool IsSeparator(char c) { return c == ' ' || c == '\t' || c == ',' || c == ';' || c == '\r'; }

// Parses separator-delimited numbers of `line` into `values`. On failure returns false and
// sets `bad` to the offending token.
bool ParseNumbers(std::string_view line, std::vector<double>* values, std::string_view* bad) {
  values->clear();
  const char* p = line.data();
  const char* end = p + line.size();
  while (true) {
    while (p < end && IsSeparator(*p)) ++p;
    if (p >= end) return true;
    double v;
    const char* q = ParseDouble(p, end, &v);
    if (q == nullptr || (q < end && !IsSeparator(*q))) {
      const char* t = p;
      while (t < end && !IsSeparator(*t) && t - p < 32) ++t;
      *bad = std::string_view(p, t - p);
      return false;
    }
    values->push_back(v);
    p = q;
  }
}

std::vector<std::string> SplitNames(std::string_view line) {
  std::vector<std::string> names;
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && IsSeparator(line[i])) ++i;
    std::size_t j = i;
    while (j < line.size() && !IsSeparator(line[j])) ++j;
    if (j > i) names.emplace_back(line.substr(i, j - i));
    i = j;
  }
  return names;
}

bool StartsNumeric(std::string_view word) {
  double v;
  return ParseDouble(word.data(), word.data() + word.size(), &v) != nullptr;
}

enum class Role { kX, kY, kZ, kR, kG, kB, kA, kNx, kNy, kNz, kRadius, kAttribute };

Role RoleOf(const std::string& lower) {
  if (lower == "x") return Role::kX;
  if (lower == "y") return Role::kY;
  if (lower == "z") return Role::kZ;
  if (lower == "r" || lower == "red") return Role::kR;
  if (lower == "g" || lower == "green") return Role::kG;
  if (lower == "b" || lower == "blue") return Role::kB;
  if (lower == "a" || lower == "alpha") return Role::kA;
  if (lower == "nx" || lower == "normal_x") return Role::kNx;
  if (lower == "ny" || lower == "normal_y") return Role::kNy;
  if (lower == "nz" || lower == "normal_z") return Role::kNz;
  if (lower == "radius") return Role::kRadius;
  return Role::kAttribute;
}

std::uint8_t ColorChannel(double v, bool unit_range) {
  if (unit_range) v *= 255.0;
  if (!(v > 0)) return 0;
  if (v >= 255) return 255;
  return static_cast<std::uint8_t>(std::lround(v));
}

// Finishes a text cloud whose colour columns hold 16-bit values (some above 255): they become
// the uint16 attributes red, green, blue (alpha) and the colour column is derived from them.
absl::StatusOr<PointSet> FinishWideColor(const ReadContext& ctx, bool has_alpha,
                                         const std::vector<double>& color_values,
                                         PointBuilder&& b) {
  const char* names[4] = {"red", "green", "blue", "alpha"};
  b.has_colors = false;
  for (int c = 0; c < (has_alpha ? 4 : 3); ++c) {
    int index = -1;
    if (absl::Status s = b.AddAttribute(ctx.name, {names[c], ScalarType::kUInt16}, &index);
        !s.ok()) {
      return s;
    }
    std::vector<double>& column = b.attributes[index];
    column.resize(b.size());
    for (std::size_t i = 0; i < b.size(); ++i) {
      column[i] = QuantizeToType(ScalarType::kUInt16, color_values[4 * i + c]);
    }
  }
  absl::StatusOr<PointSet> set = FinishPoints(ctx.name, std::move(b));
  if (!set.ok()) return set.status();
  if (std::optional<WideColor> wide = FindWideAttributes(*set); wide) DeriveColors(*wide, &*set);
  return set;
}

}  // namespace

absl::StatusOr<PointSet> ReadXyz(const ReadContext& ctx) {
  LineReader lines(ctx.bytes);
  ReadProgress progress(ctx);
  PointBuilder b;
  std::vector<Role> roles;
  std::vector<int> attribute_of_column;
  std::vector<double> values;
  std::vector<double> color_values;  // 4 per point, converted at the end
  bool have_layout = false;
  bool any_color_above_one = false;
  bool any_color_above_255 = false;
  bool any_fraction = false;
  bool has_alpha = false;
  std::string_view line;
  std::uint64_t data_lines = 0;
  const bool drop = ctx.options->drop_invalid_points;

  auto set_layout = [&](const std::vector<std::string>& names) -> absl::Status {
    roles.clear();
    attribute_of_column.assign(names.size(), -1);
    int seen[12] = {0};
    for (std::size_t i = 0; i < names.size(); ++i) {
      std::string lower = absl::AsciiStrToLower(names[i]);
      Role role = RoleOf(lower);
      if (role != Role::kAttribute && seen[static_cast<int>(role)]++ > 0) role = Role::kAttribute;
      roles.push_back(role);
    }
    const bool rgb = seen[static_cast<int>(Role::kR)] && seen[static_cast<int>(Role::kG)] &&
                     seen[static_cast<int>(Role::kB)];
    const bool normals = seen[static_cast<int>(Role::kNx)] && seen[static_cast<int>(Role::kNy)] &&
                         seen[static_cast<int>(Role::kNz)];
    has_alpha = rgb && seen[static_cast<int>(Role::kA)];
    std::size_t extra = 0;
    for (std::size_t i = 0; i < roles.size(); ++i) {
      Role& role = roles[i];
      if ((!rgb && (role == Role::kR || role == Role::kG || role == Role::kB)) ||
          (!has_alpha && role == Role::kA) ||
          (!normals && (role == Role::kNx || role == Role::kNy || role == Role::kNz))) {
        role = Role::kAttribute;
      }
      if (role == Role::kAttribute) {
        if (absl::Status s = CheckAttributeCount(ctx, ++extra); !s.ok()) return s;
        if (absl::Status s =
                b.AddAttribute(ctx.name, {names[i], ScalarType::kFloat64}, &attribute_of_column[i]);
            !s.ok()) {
          return ErrorAtLine(ctx.name, lines.line(), std::string(s.message()));
        }
      }
    }
    b.has_colors = rgb;
    b.has_normals = normals;
    b.has_radii = seen[static_cast<int>(Role::kRadius)] > 0;
    have_layout = true;
    return absl::OkStatus();
  };

  bool first = true;
  while (lines.Next(&line)) {
    if ((lines.line() & 0x3FFF) == 0 && !progress.Update(lines.offset())) {
      return CancelledRead(ctx.name);
    }
    std::string_view body = line;
    while (!body.empty() && IsSeparator(body.front())) body.remove_prefix(1);
    if (body.empty()) continue;
    const bool comment = body[0] == '#' || body.substr(0, 2) == "//";
    if (!have_layout && first) {
      std::string_view stripped = body;
      while (!stripped.empty() && (stripped[0] == '#' || stripped[0] == '/')) {
        stripped.remove_prefix(1);
      }
      std::vector<std::string> names = SplitNames(stripped);
      if (!names.empty() && !StartsNumeric(names[0])) {
        std::vector<std::string> lower;
        for (const auto& n : names) lower.push_back(absl::AsciiStrToLower(n));
        auto has = [&](const char* n) { return std::count(lower.begin(), lower.end(), n) > 0; };
        if (has("x") && has("y") && has("z")) {
          if (absl::Status s = set_layout(names); !s.ok()) return s;
          first = false;
          continue;
        }
        if (!comment) {
          return ErrorAtLine(ctx.name, lines.line(),
                             "header line does not name x, y and z columns");
        }
      }
    }
    if (comment) continue;
    std::string_view bad;
    if (!ParseNumbers(body, &values, &bad)) {
      return ErrorAtLine(ctx.name, lines.line(),
                         absl::StrCat("expected a number, found '", AbslView(bad), "'"));
    }
    if (!have_layout) {
      if (first && values.size() == 1 && values[0] >= 0 && values[0] == std::floor(values[0])) {
        first = false;  // a leading point count (.pts)
        continue;
      }
      if (values.size() < 3) {
        return ErrorAtLine(
            ctx.name, lines.line(),
            absl::StrCat("expected at least 3 values (x y z), found ", values.size()));
      }
      std::vector<std::string> names;
      static const char* kDefault[] = {"x", "y", "z", "red", "green", "blue", "nx", "ny", "nz"};
      const std::size_t named = values.size() >= 9 ? 9 : (values.size() >= 6 ? 6 : 3);
      for (std::size_t i = 0; i < values.size(); ++i) {
        names.push_back(i < named ? kDefault[i] : absl::StrCat("column_", i));
      }
      if (absl::Status s = set_layout(names); !s.ok()) return s;
    }
    first = false;
    if (values.size() != roles.size()) {
      return ErrorAtLine(ctx.name, lines.line(),
                         absl::StrCat("expected ", roles.size(), " values, found ", values.size()));
    }
    if (++data_lines > ctx.options->limits.max_points) {
      return LimitError(ctx.name, absl::StrCat("more than ", ctx.options->limits.max_points,
                                               " points (line ", lines.line(), ")"));
    }
    double xyz[3] = {0, 0, 0};
    double rgba[4] = {0, 0, 0, 255};
    Eigen::Vector3f normal = Eigen::Vector3f::Zero();
    float radius = 0;
    for (std::size_t i = 0; i < values.size(); ++i) {
      const double v = values[i];
      switch (roles[i]) {
        case Role::kX:
          xyz[0] = v;
          break;
        case Role::kY:
          xyz[1] = v;
          break;
        case Role::kZ:
          xyz[2] = v;
          break;
        case Role::kR:
          rgba[0] = v;
          break;
        case Role::kG:
          rgba[1] = v;
          break;
        case Role::kB:
          rgba[2] = v;
          break;
        case Role::kA:
          rgba[3] = v;
          break;
        case Role::kNx:
          normal.x() = v;
          break;
        case Role::kNy:
          normal.y() = v;
          break;
        case Role::kNz:
          normal.z() = v;
          break;
        case Role::kRadius:
          radius = v;
          break;
        case Role::kAttribute:
          break;
      }
    }
    if (!FiniteXyz(xyz[0], xyz[1], xyz[2])) {
      if (!drop) {
        return ErrorAtLine(ctx.name, lines.line(),
                           absl::StrCat("point ", b.size() + ctx.report->dropped_invalid,
                                        " has a non-finite coordinate"));
      }
      ++ctx.report->dropped_invalid;
      continue;
    }
    b.xyz.insert(b.xyz.end(), xyz, xyz + 3);
    for (std::size_t i = 0; i < values.size(); ++i) {
      if (attribute_of_column[i] >= 0) b.attributes[attribute_of_column[i]].push_back(values[i]);
    }
    if (b.has_colors) {
      for (int k = 0; k < (has_alpha ? 4 : 3); ++k) {
        any_color_above_one |= rgba[k] > 1.0;
        any_color_above_255 |= rgba[k] > 255.0;
        any_fraction |= rgba[k] != std::floor(rgba[k]);
      }
      color_values.insert(color_values.end(), rgba, rgba + 4);
    }
    if (b.has_normals) b.normals.push_back(normal);
    if (b.has_radii) b.radii.push_back(radius);
  }
  ctx.report->points_in_file = b.size() + ctx.report->dropped_invalid;
  ctx.report->format_detail = "xyz text";
  if (b.has_colors && any_color_above_255 && !any_fraction) {
    // 16-bit colour: the values as uint16 attributes, the colour column derived (WideColor).
    return FinishWideColor(ctx, has_alpha, color_values, std::move(b));
  }
  if (b.has_colors) {
    // Colours are 0..255 unless every value lies in [0, 1] with some fractions.
    const bool unit = !any_color_above_one && any_fraction;
    b.colors.resize(b.size());
    for (std::size_t i = 0; i < b.size(); ++i) {
      const double* c = &color_values[4 * i];
      b.colors[i] =
          Rgba{ColorChannel(c[0], unit), ColorChannel(c[1], unit), ColorChannel(c[2], unit),
               has_alpha ? ColorChannel(c[3], unit) : std::uint8_t{255}};
    }
  }
  return FinishPoints(ctx.name, std::move(b));
}

absl::StatusOr<PointSet> ReadObj(const ReadContext& ctx) {
  LineReader lines(ctx.bytes);
  ReadProgress progress(ctx);
  PointBuilder b;
  std::vector<double> values;
  std::vector<double> color_values;
  std::vector<Eigen::Vector3f> normals;
  bool any_color = false;
  bool above_one = false;
  std::string_view line;
  const bool drop = ctx.options->drop_invalid_points;
  std::uint64_t vertices = 0;
  while (lines.Next(&line)) {
    if ((lines.line() & 0x3FFF) == 0 && !progress.Update(lines.offset())) {
      return CancelledRead(ctx.name);
    }
    std::string_view body = line;
    while (!body.empty() && (body.front() == ' ' || body.front() == '\t')) body.remove_prefix(1);
    const bool is_v = body.size() > 1 && body[0] == 'v' && (body[1] == ' ' || body[1] == '\t');
    const bool is_vn =
        body.size() > 2 && body[0] == 'v' && body[1] == 'n' && (body[2] == ' ' || body[2] == '\t');
    if (!is_v && !is_vn) continue;
    std::string_view bad;
    if (!ParseNumbers(body.substr(is_v ? 1 : 2), &values, &bad)) {
      return ErrorAtLine(ctx.name, lines.line(),
                         absl::StrCat("expected a number, found '", AbslView(bad), "'"));
    }
    if (values.size() < 3) {
      return ErrorAtLine(ctx.name, lines.line(),
                         absl::StrCat("expected 3 coordinates, found ", values.size()));
    }
    if (is_vn) {
      if (normals.size() < ctx.options->limits.max_points)
        normals.emplace_back(values[0], values[1], values[2]);
      continue;
    }
    if (++vertices > ctx.options->limits.max_points) {
      return LimitError(ctx.name, absl::StrCat("more than ", ctx.options->limits.max_points,
                                               " vertices (line ", lines.line(), ")"));
    }
    if (!FiniteXyz(values[0], values[1], values[2])) {
      if (!drop) {
        return ErrorAtLine(ctx.name, lines.line(),
                           absl::StrCat("vertex ", vertices - 1, " has a non-finite coordinate"));
      }
      ++ctx.report->dropped_invalid;
      continue;
    }
    b.xyz.insert(b.xyz.end(), values.begin(), values.begin() + 3);
    if (values.size() >= 6) {
      any_color = true;
      for (int k = 3; k < 6; ++k) above_one |= values[k] > 1.0;
      color_values.insert(color_values.end(), values.begin() + 3, values.begin() + 6);
    } else {
      color_values.insert(color_values.end(), {-1.0, -1.0, -1.0});
    }
  }
  ctx.report->points_in_file = vertices;
  ctx.report->format_detail = "obj vertices";
  if (any_color) {
    b.has_colors = true;
    b.colors.resize(b.size());
    for (std::size_t i = 0; i < b.size(); ++i) {
      const double* c = &color_values[3 * i];
      if (c[0] < 0 && c[1] < 0 && c[2] < 0) continue;  // no colour: white
      b.colors[i] = Rgba{ColorChannel(c[0], !above_one), ColorChannel(c[1], !above_one),
                         ColorChannel(c[2], !above_one), 255};
    }
  }
  if (!normals.empty() && normals.size() == vertices && ctx.report->dropped_invalid == 0) {
    b.has_normals = true;
    b.normals = std::move(normals);
  }
  return FinishPoints(ctx.name, std::move(b));
}

absl::StatusOr<std::string> WriteXyz(const PointSet& set, char separator,
                                     const Interrupter* interrupter) {
  for (const AttributeSpec& spec : set.attributes()) {
    if (spec.name.empty() || spec.name.find_first_of(" \t\r\n,;#") != std::string::npos ||
        StartsNumeric(spec.name)) {
      return absl::InvalidArgumentError(
          absl::StrCat("attribute name '", spec.name, "' cannot be written as a text column"));
    }
  }
  // Column names are matched case-insensitively when read back, so they must differ so too.
  const WritePlan plan =
      PlanWrite(set,
                {"x", "y", "z", "r", "g", "b", "a", "red", "green", "blue", "alpha", "nx", "ny",
                 "nz", "normal_x", "normal_y", "normal_z", "radius"},
                /*fold_case=*/true, /*wide_as_color=*/true);
  const std::vector<Slot>& slots = plan.slots;
  bool alpha = plan.wide.has_value() && plan.wide->alpha >= 0;
  if (set.has_colors() && !plan.wide.has_value()) {
    for (Slot s : slots) alpha |= set.colors()[s].a != 255;
  }
  std::string out = "x";
  auto name = [&](std::string_view n) {
    out += separator;
    out.append(n);
  };
  name("y");
  name("z");
  if (set.has_colors()) {
    name("red");
    name("green");
    name("blue");
    if (alpha) name("alpha");
  }
  if (set.has_normals()) {
    name("nx");
    name("ny");
    name("nz");
  }
  if (set.has_radii()) name("radius");
  for (const std::string& n : plan.attribute_names) name(n);
  out += '\n';
  WriteProgress progress(interrupter, slots.size());
  for (std::size_t i = 0; i < slots.size(); ++i) {
    if (!progress.Update(i)) return absl::CancelledError("write cancelled");
    const Slot s = slots[i];
    const Eigen::Vector3d w = plan.World(s);
    for (int k = 0; k < 3; ++k) {
      if (k > 0) out += separator;
      AppendDouble(w[k], &out);
    }
    if (set.has_colors()) {
      const Rgba c = set.colors()[s];
      std::int64_t channels[4] = {c.r, c.g, c.b, c.a};
      if (plan.wide.has_value()) {
        const int wide[4] = {plan.wide->red, plan.wide->green, plan.wide->blue, plan.wide->alpha};
        for (int k = 0; k < 4; ++k) {
          channels[k] = wide[k] >= 0 ? static_cast<std::int64_t>(set.attribute(wide[k])[s]) : 65535;
        }
      }
      for (int k = 0; k < (alpha ? 4 : 3); ++k) {
        out += separator;
        AppendInt(channels[k], &out);
      }
    }
    if (set.has_normals()) {
      for (int k = 0; k < 3; ++k) {
        out += separator;
        AppendFloat(set.normals()[s][k], &out);
      }
    }
    if (set.has_radii()) {
      out += separator;
      AppendFloat(set.radii()[s], &out);
    }
    for (int a : plan.attributes) {
      out += separator;
      // Exact decimal of the stored double: the column comes back as float64.
      const ScalarType type = set.attributes()[a].type;
      const double value = set.attribute(a)[s];
      if (IsIntegerType(type)) {
        AppendNumber(type, value, &out);
      } else {
        AppendDouble(value, &out);
      }
    }
    out += '\n';
  }
  ReportProgress(interrupter, "write", 1.0);
  return out;
}

absl::StatusOr<std::string> WriteObj(const PointSet& set, const Interrupter* interrupter) {
  const WritePlan plan = PlanWrite(set, {}, /*fold_case=*/false, /*wide_as_color=*/false);
  const std::vector<Slot>& slots = plan.slots;
  std::string out = "# scanclean point export: vertices only\n";
  WriteProgress progress(interrupter, slots.size());
  for (std::size_t i = 0; i < slots.size(); ++i) {
    if (!progress.Update(i)) return absl::CancelledError("write cancelled");
    const Slot s = slots[i];
    out += 'v';
    const Eigen::Vector3d w = plan.World(s);
    for (int k = 0; k < 3; ++k) {
      out += ' ';
      AppendDouble(w[k], &out);
    }
    if (set.has_colors()) {
      const Rgba c = set.colors()[s];
      for (int v : {int{c.r}, int{c.g}, int{c.b}}) {
        out += ' ';
        AppendDouble(v / 255.0, &out);
      }
    }
    out += '\n';
  }
  if (set.has_normals()) {
    for (Slot s : slots) {
      out += "vn";
      for (int k = 0; k < 3; ++k) {
        out += ' ';
        AppendFloat(set.normals()[s][k], &out);
      }
      out += '\n';
    }
  }
  ReportProgress(interrupter, "write", 1.0);
  return out;
}

}  // namespace scanclean::io_internal
