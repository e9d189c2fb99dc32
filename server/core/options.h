// Options declared once. An OptionList binds each option of a plain options struct -- key, type,
// range or choices, unit, help -- to its member, and that one declaration yields the key=value
// parser, the range checks of the struct's Validate() and the description that ListTools,
// `scanclean tools` and the parameter tables of docs/tools/*.md print. A default lives only in
// the struct (its in-line initialiser): the description reads it from a default-constructed
// struct.
//
// How a tool declares its options (server/tools/smoother.cc is an example):
//
//   const OptionList<SmoothOptions>& SmoothOptionList() {
//     static const auto* const list = new OptionList<SmoothOptions>(
//         OptionList<SmoothOptions>()
//             .Real("alpha", &SmoothOptions::alpha, OptionRange::Closed(-2, 2), "blend ...")
//             .Include(&SmoothOptions::mls, MlsOptionList(), "mls.", {"degree", "h", ...})
//             .Real("border", &SmoothOptions::border, OptionRange::AtLeast(0), "...")
//             .Unit("world units")
//             .Threads(&SmoothOptions::threads));
//     return *list;
//   }
//   absl::Status Validate(const SmoothOptions& o) { return SmoothOptionList().Validate(o); }
//
// An option whose default the tool chooses from the data ("auto") is either a std::optional
// member (nullopt = auto; Int and Real accept std::optional<int> and std::optional<double>) or
// a plain member with a sentinel declared by AutoAt(sentinel). Either way it is listed with the
// default "auto", the parser reads `key=auto`, and explicit values are checked against the
// declared range. An std::optional that means "off" rather than auto takes OffWhenUnset().
#ifndef SCANCLEAN_SERVER_CORE_OPTIONS_H_
#define SCANCLEAN_SERVER_CORE_OPTIONS_H_

#include <Eigen/Core>
#include <cstdint>
#include <functional>
#include <initializer_list>
#include <limits>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace scanclean {

// key=value strings, as a tool request carries them.
using OptionValues = std::map<std::string, std::string>;

// The value an option takes, as its string is parsed.
enum class OptionType {
  kInt,      // a decimal integer
  kReal,     // a finite decimal number
  kBool,     // 0 or 1
  kChoice,   // one of a list of names
  kVector3,  // x,y,z: three finite numbers
  kSeed,     // an unsigned 64-bit integer
  kBrush,    // a brush spec (ParseBrush in server/core/brush.h)
};

// "int", "real", "bool", "choice", "vector3", "seed", "brush".
std::string_view OptionTypeName(OptionType type);

// The spelling of "chosen from the data" in values and defaults.
inline constexpr std::string_view kAutoValue = "auto";

// The numbers an option accepts: from min to max, either end open or infinite.
struct OptionRange {
  double min = -std::numeric_limits<double>::infinity();
  double max = std::numeric_limits<double>::infinity();
  bool min_open = false;
  bool max_open = false;

  static constexpr OptionRange Closed(double lo, double hi) { return {lo, hi, false, false}; }
  // (lo, hi]
  static constexpr OptionRange OpenClosed(double lo, double hi) { return {lo, hi, true, false}; }
  // (lo, hi)
  static constexpr OptionRange Open(double lo, double hi) { return {lo, hi, true, true}; }
  // [lo, inf)
  static constexpr OptionRange AtLeast(double lo) {
    return {lo, std::numeric_limits<double>::infinity(), false, false};
  }
  // Any finite number.
  static constexpr OptionRange Finite() { return {}; }

  // True when `value` is finite and within the range.
  bool Contains(double value) const;
};

// One option as it is listed (ListTools, `scanclean tools`, docs/tools/*.md).
struct OptionInfo {
  std::string name;
  OptionType type = OptionType::kReal;
  // The default as the parser reads it: a value, "auto" when the tool chooses it from the data
  // (auto_default), or empty when the option is off unless given, or required.
  std::string default_value;
  std::string help;
  bool auto_default = false;
  bool required = false;
  // Bounds of explicit numeric values, when bounded; an exclusive end is not accepted itself.
  std::optional<double> min;
  std::optional<double> max;
  bool min_exclusive = false;
  bool max_exclusive = false;
  std::vector<std::string> choices;  // kChoice (and the scope key): the accepted names
  std::string unit;                  // of numeric values; empty when dimensionless
};

// The accepted values in words, as error messages and listings print them: "an integer in
// [3, 256]", "a number in (0, 100] or auto", "linear or max", "x,y,z (three finite numbers)".
std::string AcceptedValues(const OptionInfo& info);

// The range part of AcceptedValues for numbers: "[3, 256]", "(0, 100]", ">= 0", "" (any).
std::string RangeText(const OptionInfo& info);

// A number as the parser reads it back exactly: the shortest decimal that round-trips.
std::string FormatOptionNumber(double value);

// One name of a choice option and the value it stands for.
template <typename E>
struct OptionChoice {
  std::string_view name;
  E value;
};

// The value named `name` in `choices`; false when there is none.
template <typename E>
bool ParseChoice(std::type_identity_t<std::span<const OptionChoice<E>>> choices,
                 std::string_view name, E* value) {
  for (const OptionChoice<E>& c : choices) {
    if (c.name == name) {
      *value = c.value;
      return true;
    }
  }
  return false;
}

// The name of `value` in `choices`, or "?" when it has none.
template <typename E>
std::string_view ChoiceName(std::type_identity_t<std::span<const OptionChoice<E>>> choices,
                            E value) {
  for (const OptionChoice<E>& c : choices) {
    if (c.value == value) return c.name;
  }
  return "?";
}

namespace options_internal {

bool ParseInteger(std::string_view text, std::int64_t* value);
bool ParseUnsigned(std::string_view text, std::uint64_t* value);
bool ParseNumber(std::string_view text, double* value);  // finite only
bool ParseVector(std::string_view text, Eigen::Vector3d* value);
std::string FormatVector(const Eigen::Vector3d& value);
OptionInfo MakeInfo(std::string name, OptionType type, const OptionRange& range, std::string help);
absl::Status BadValue(std::string_view owner, std::string_view key, std::string_view value,
                      const OptionInfo& info);
absl::Status OutOfRange(std::string_view path, const OptionInfo& info, std::string_view value);
absl::Status UnknownKey(std::string_view owner, std::string_view key,
                        const std::vector<std::string>& keys);
absl::Status Prefixed(std::string_view owner, const absl::Status& status);
[[noreturn]] void DeclarationError(std::string_view what, std::string_view key);

}  // namespace options_internal

// The declared options of `Options` (see the file comment). Build it once (a function-local
// static) and keep it: parsing, validation and descriptions read it concurrently.
template <typename Options>
class OptionList {
 public:
  // One declared option. `parse` sets the member from a string (false: not an accepted value,
  // range included), `format` prints the member as `parse` reads it back ("auto" for the auto
  // state, empty when off), `valid` checks the member (the declared range).
  struct Entry {
    OptionInfo info;     // default_value is filled in by Describe()
    std::string path;    // the name in Validate messages ("mls.h" inside an included group)
    bool listed = true;  // false: checked by Validate but not a key (an included group's rest)
    std::function<bool(std::string_view, Options&)> parse;
    std::function<std::string(const Options&)> format;
    std::function<bool(const Options&)> valid;
  };

  // --- Declarations, in the order they are listed -------------------------------------------

  // An integer (int member, or std::optional<int>: nullopt = auto).
  OptionList& Int(std::string name, int Options::*field, OptionRange range, std::string help) {
    return AddInteger(std::move(name), field, range, std::move(help));
  }
  OptionList& Int(std::string name, std::optional<int> Options::*field, OptionRange range,
                  std::string help) {
    return AddOptional<int>(std::move(name), OptionType::kInt, field, range, std::move(help));
  }
  // A finite number (double or float member, or std::optional<double>: nullopt = auto). A
  // float member's range is checked on the parsed double, before the conversion.
  OptionList& Real(std::string name, double Options::*field, OptionRange range, std::string help) {
    return AddReal(std::move(name), field, range, std::move(help));
  }
  OptionList& Real(std::string name, float Options::*field, OptionRange range, std::string help) {
    return AddReal(std::move(name), field, range, std::move(help));
  }
  OptionList& Real(std::string name, std::optional<double> Options::*field, OptionRange range,
                   std::string help) {
    return AddOptional<double>(std::move(name), OptionType::kReal, field, range, std::move(help));
  }
  // 0 or 1.
  OptionList& Bool(std::string name, bool Options::*field, std::string help);
  // One of `choices` (the table lives with the enum; keep it alive, e.g. a constexpr array).
  template <typename E>
  OptionList& Choice(std::string name, E Options::*field,
                     std::type_identity_t<std::span<const OptionChoice<E>>> choices,
                     std::string help);
  // x,y,z; nullopt = off (not given).
  OptionList& Vector3(std::string name, std::optional<Eigen::Vector3d> Options::*field,
                      std::string help);
  // An unsigned 64-bit integer.
  OptionList& Seed(std::string name, std::uint64_t Options::*field, std::string help);
  // The `threads` option every tool has: worker threads, 0 = every core.
  OptionList& Threads(int Options::*field);
  // The options of a member struct, declared once in its own list. `prefix` goes before their
  // names in Validate messages ("mls."). Only `keys` become keys of this list (all when
  // empty); the group's other options and its rules are still checked by Validate.
  template <typename Group>
  OptionList& Include(Group Options::*member, const OptionList<Group>& group,
                      std::string_view prefix, std::initializer_list<std::string_view> keys = {});

  // --- Modifiers of the option declared last (Help: of any key) -----------------------------

  OptionList& Unit(std::string unit) {
    Last().info.unit = std::move(unit);
    return *this;
  }
  // The member value `sentinel` (inside the range) means "chosen from the data": it is listed
  // and printed as auto, and `key=auto` parses to it.
  OptionList& AutoAt(double sentinel);
  // For a std::optional member: nullopt means off (listed with an empty default), not auto.
  OptionList& OffWhenUnset();
  // The range of the numeric `key` narrowed for this list, without auto (an included option
  // whose auto sentinel means nothing here): the parser, Validate and the listing take it.
  OptionList& Narrow(std::string_view key, OptionRange range);
  // The help of `key` worded for this list (an included option that means more here).
  OptionList& Help(std::string_view key, std::string help);
  // A rule across options, checked by Validate after every option's range.
  OptionList& Check(std::function<absl::Status(const Options&)> rule) {
    rules_.push_back(std::move(rule));
    return *this;
  }

  // --- Use ----------------------------------------------------------------------------------

  // The options from `values` over the defaults, validated. Unknown keys and values outside
  // what a key accepts are InvalidArgument naming `owner` (the tool), the key and the accepted
  // values; a failed rule is Validate's message prefixed with `owner`.
  absl::StatusOr<Options> Parse(const OptionValues& values, std::string_view owner) const;
  // Every option's range (listed or not), then the rules. InvalidArgument "<prefix><name>
  // must be <accepted values>, got <value>".
  absl::Status Validate(const Options& options, std::string_view prefix = "") const;
  // The listed options with their defaults (from a default-constructed Options).
  std::vector<OptionInfo> Describe() const;
  // Every listed key with its value in `options`, as Parse reads it back.
  OptionValues Format(const Options& options) const;
  std::vector<std::string> Keys() const;
  bool HasKey(std::string_view key) const { return Find(key) != nullptr; }
  const std::vector<Entry>& entries() const { return entries_; }

 private:
  template <typename G>
  friend class OptionList;

  Entry& Last() {
    if (entries_.empty()) options_internal::DeclarationError("modifier before any option", "");
    return entries_.back();
  }
  const Entry* Find(std::string_view key) const {
    for (const Entry& e : entries_) {
      if (e.listed && e.info.name == key) return &e;
    }
    return nullptr;
  }
  OptionList& Add(Entry entry) {
    if (Find(entry.info.name) != nullptr) {
      options_internal::DeclarationError("declared twice", entry.info.name);
    }
    entry.path = entry.info.name;
    entries_.push_back(std::move(entry));
    return *this;
  }
  template <typename T>
  OptionList& AddInteger(std::string name, T Options::*field, OptionRange range, std::string help);
  template <typename T>
  OptionList& AddReal(std::string name, T Options::*field, OptionRange range, std::string help);
  template <typename T>
  OptionList& AddOptional(std::string name, OptionType type, std::optional<T> Options::*field,
                          OptionRange range, std::string help);

  std::vector<Entry> entries_;
  std::vector<std::function<absl::Status(const Options&)>> rules_;
};

// --- Implementation ---------------------------------------------------------------------------

template <typename Options>
template <typename T>
OptionList<Options>& OptionList<Options>::AddInteger(std::string name, T Options::*field,
                                                     OptionRange range, std::string help) {
  Entry e;
  e.info = options_internal::MakeInfo(std::move(name), OptionType::kInt, range, std::move(help));
  e.parse = [field, range](std::string_view text, Options& o) {
    std::int64_t v = 0;
    if (!options_internal::ParseInteger(text, &v) || !range.Contains(static_cast<double>(v))) {
      return false;
    }
    o.*field = static_cast<T>(v);
    return true;
  };
  e.format = [field](const Options& o) {
    return FormatOptionNumber(static_cast<double>(o.*field));
  };
  e.valid = [field, range](const Options& o) {
    return range.Contains(static_cast<double>(o.*field));
  };
  return Add(std::move(e));
}

template <typename Options>
template <typename T>
OptionList<Options>& OptionList<Options>::AddReal(std::string name, T Options::*field,
                                                  OptionRange range, std::string help) {
  Entry e;
  e.info = options_internal::MakeInfo(std::move(name), OptionType::kReal, range, std::move(help));
  e.parse = [field, range](std::string_view text, Options& o) {
    double v = 0;
    if (!options_internal::ParseNumber(text, &v) || !range.Contains(v)) return false;
    o.*field = static_cast<T>(v);
    return true;
  };
  e.format = [field](const Options& o) {
    return FormatOptionNumber(static_cast<double>(o.*field));
  };
  e.valid = [field, range](const Options& o) {
    return range.Contains(static_cast<double>(o.*field));
  };
  return Add(std::move(e));
}

template <typename Options>
template <typename T>
OptionList<Options>& OptionList<Options>::AddOptional(std::string name, OptionType type,
                                                      std::optional<T> Options::*field,
                                                      OptionRange range, std::string help) {
  Entry e;
  e.info = options_internal::MakeInfo(std::move(name), type, range, std::move(help));
  e.info.auto_default = true;
  const bool integer = type == OptionType::kInt;
  e.parse = [field, range, integer](std::string_view text, Options& o) {
    if (text == kAutoValue) {
      o.*field = std::nullopt;
      return true;
    }
    double v = 0;
    if (integer) {
      std::int64_t i = 0;
      if (!options_internal::ParseInteger(text, &i)) return false;
      v = static_cast<double>(i);
    } else if (!options_internal::ParseNumber(text, &v)) {
      return false;
    }
    if (!range.Contains(v)) return false;
    o.*field = static_cast<T>(v);
    return true;
  };
  e.format = [field](const Options& o) {
    const std::optional<T>& v = o.*field;
    return v.has_value() ? FormatOptionNumber(static_cast<double>(*v)) : std::string(kAutoValue);
  };
  e.valid = [field, range](const Options& o) {
    const std::optional<T>& v = o.*field;
    return !v.has_value() || range.Contains(static_cast<double>(*v));
  };
  return Add(std::move(e));
}

template <typename Options>
OptionList<Options>& OptionList<Options>::Bool(std::string name, bool Options::*field,
                                               std::string help) {
  Entry e;
  e.info = options_internal::MakeInfo(std::move(name), OptionType::kBool, OptionRange::Closed(0, 1),
                                      std::move(help));
  e.parse = [field](std::string_view text, Options& o) {
    if (text != "0" && text != "1") return false;
    o.*field = text == "1";
    return true;
  };
  e.format = [field](const Options& o) { return std::string(o.*field ? "1" : "0"); };
  e.valid = [](const Options&) { return true; };
  return Add(std::move(e));
}

template <typename Options>
template <typename E>
OptionList<Options>& OptionList<Options>::Choice(
    std::string name, E Options::*field,
    std::type_identity_t<std::span<const OptionChoice<E>>> choices, std::string help) {
  Entry e;
  e.info = options_internal::MakeInfo(std::move(name), OptionType::kChoice, OptionRange::Finite(),
                                      std::move(help));
  for (const OptionChoice<E>& c : choices) e.info.choices.emplace_back(c.name);
  e.parse = [field, choices](std::string_view text, Options& o) {
    return ParseChoice(choices, text, &(o.*field));
  };
  e.format = [field, choices](const Options& o) {
    return std::string(ChoiceName(choices, o.*field));
  };
  e.valid = [field, choices](const Options& o) {
    E probe{};
    return ParseChoice(choices, ChoiceName(choices, o.*field), &probe);
  };
  return Add(std::move(e));
}

template <typename Options>
OptionList<Options>& OptionList<Options>::Vector3(std::string name,
                                                  std::optional<Eigen::Vector3d> Options::*field,
                                                  std::string help) {
  Entry e;
  e.info = options_internal::MakeInfo(std::move(name), OptionType::kVector3, OptionRange::Finite(),
                                      std::move(help));
  e.parse = [field](std::string_view text, Options& o) {
    Eigen::Vector3d v;
    if (!options_internal::ParseVector(text, &v)) return false;
    o.*field = v;
    return true;
  };
  e.format = [field](const Options& o) {
    const std::optional<Eigen::Vector3d>& v = o.*field;
    return v.has_value() ? options_internal::FormatVector(*v) : std::string();
  };
  e.valid = [field](const Options& o) {
    const std::optional<Eigen::Vector3d>& v = o.*field;
    return !v.has_value() || v->allFinite();
  };
  return Add(std::move(e));
}

template <typename Options>
OptionList<Options>& OptionList<Options>::Seed(std::string name, std::uint64_t Options::*field,
                                               std::string help) {
  Entry e;
  e.info = options_internal::MakeInfo(std::move(name), OptionType::kSeed, OptionRange::AtLeast(0),
                                      std::move(help));
  e.parse = [field](std::string_view text, Options& o) {
    return options_internal::ParseUnsigned(text, &(o.*field));
  };
  e.format = [field](const Options& o) { return std::to_string(o.*field); };
  e.valid = [](const Options&) { return true; };
  return Add(std::move(e));
}

template <typename Options>
OptionList<Options>& OptionList<Options>::Threads(int Options::*field) {
  return Int("threads", field, OptionRange::Closed(0, 1024), "worker threads, 0 = every core");
}

template <typename Options>
template <typename Group>
OptionList<Options>& OptionList<Options>::Include(Group Options::*member,
                                                  const OptionList<Group>& group,
                                                  std::string_view prefix,
                                                  std::initializer_list<std::string_view> keys) {
  for (std::string_view key : keys) {
    if (group.Find(key) == nullptr)
      options_internal::DeclarationError("no such key to include", key);
  }
  for (const typename OptionList<Group>::Entry& inner : group.entries_) {
    Entry e;
    e.info = inner.info;
    e.listed = inner.listed;
    if (keys.size() > 0) {
      e.listed = false;
      for (std::string_view key : keys) e.listed |= inner.listed && key == inner.info.name;
    }
    if (e.listed && Find(inner.info.name) != nullptr) {
      options_internal::DeclarationError("declared twice", inner.info.name);
    }
    e.path = std::string(prefix) + inner.path;
    e.parse = [member, f = inner.parse](std::string_view text, Options& o) {
      return f(text, o.*member);
    };
    e.format = [member, f = inner.format](const Options& o) { return f(o.*member); };
    e.valid = [member, f = inner.valid](const Options& o) { return f(o.*member); };
    entries_.push_back(std::move(e));
  }
  for (const auto& rule : group.rules_) {
    rules_.push_back([member, rule](const Options& o) { return rule(o.*member); });
  }
  return *this;
}

template <typename Options>
OptionList<Options>& OptionList<Options>::AutoAt(double sentinel) {
  Entry& e = Last();
  const std::string at = FormatOptionNumber(sentinel);
  e.info.auto_default = true;
  e.parse = [f = e.parse, at](std::string_view text, Options& o) {
    return f(text == kAutoValue ? std::string_view(at) : text, o);
  };
  e.format = [f = e.format, at](const Options& o) {
    std::string s = f(o);
    return s == at ? std::string(kAutoValue) : s;
  };
  return *this;
}

template <typename Options>
OptionList<Options>& OptionList<Options>::OffWhenUnset() {
  Entry& e = Last();
  e.info.auto_default = false;
  e.parse = [f = e.parse](std::string_view text, Options& o) {
    return text != kAutoValue && f(text, o);
  };
  e.format = [f = e.format](const Options& o) {
    std::string s = f(o);
    return s == kAutoValue ? std::string() : s;
  };
  return *this;
}

template <typename Options>
OptionList<Options>& OptionList<Options>::Narrow(std::string_view key, OptionRange range) {
  for (Entry& e : entries_) {
    if (!e.listed || e.info.name != key) continue;
    const OptionInfo narrowed =
        options_internal::MakeInfo(e.info.name, e.info.type, range, e.info.help);
    e.info.min = narrowed.min;
    e.info.max = narrowed.max;
    e.info.min_exclusive = narrowed.min_exclusive;
    e.info.max_exclusive = narrowed.max_exclusive;
    e.info.auto_default = false;
    e.parse = [f = e.parse, range](std::string_view text, Options& o) {
      double v = 0.0;
      return text != kAutoValue && options_internal::ParseNumber(text, &v) && range.Contains(v) &&
             f(text, o);
    };
    e.valid = [f = e.valid, format = e.format, range](const Options& o) {
      double v = 0.0;
      return f(o) && options_internal::ParseNumber(format(o), &v) && range.Contains(v);
    };
    return *this;
  }
  options_internal::DeclarationError("no such key for Narrow", key);
}

template <typename Options>
OptionList<Options>& OptionList<Options>::Help(std::string_view key, std::string help) {
  for (Entry& e : entries_) {
    if (e.listed && e.info.name == key) {
      e.info.help = std::move(help);
      return *this;
    }
  }
  options_internal::DeclarationError("no such key for Help", key);
}

template <typename Options>
absl::StatusOr<Options> OptionList<Options>::Parse(const OptionValues& values,
                                                   std::string_view owner) const {
  Options options{};
  for (const auto& [key, text] : values) {
    const Entry* e = Find(key);
    if (e == nullptr) return options_internal::UnknownKey(owner, key, Keys());
    if (!e->parse(text, options)) return options_internal::BadValue(owner, key, text, e->info);
  }
  if (absl::Status s = Validate(options); !s.ok()) return options_internal::Prefixed(owner, s);
  return options;
}

template <typename Options>
absl::Status OptionList<Options>::Validate(const Options& options, std::string_view prefix) const {
  for (const Entry& e : entries_) {
    if (!e.valid(options)) {
      return options_internal::OutOfRange(std::string(prefix) + e.path, e.info, e.format(options));
    }
  }
  for (const auto& rule : rules_) {
    if (absl::Status s = rule(options); !s.ok()) return s;
  }
  return absl::OkStatus();
}

template <typename Options>
std::vector<OptionInfo> OptionList<Options>::Describe() const {
  const Options defaults{};
  std::vector<OptionInfo> out;
  for (const Entry& e : entries_) {
    if (!e.listed) continue;
    OptionInfo info = e.info;
    info.default_value = e.format(defaults);
    info.auto_default = info.default_value == kAutoValue;
    out.push_back(std::move(info));
  }
  return out;
}

template <typename Options>
OptionValues OptionList<Options>::Format(const Options& options) const {
  OptionValues out;
  for (const Entry& e : entries_) {
    if (e.listed) out.emplace(e.info.name, e.format(options));
  }
  return out;
}

template <typename Options>
std::vector<std::string> OptionList<Options>::Keys() const {
  std::vector<std::string> out;
  for (const Entry& e : entries_) {
    if (e.listed) out.push_back(e.info.name);
  }
  return out;
}

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_CORE_OPTIONS_H_
