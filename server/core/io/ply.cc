#include "server/core/io/ply.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <optional>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "server/core/status_util.h"

namespace scanclean::io_internal {
namespace {

enum class Encoding { kAscii, kBinaryLittle, kBinaryBig };

struct Property {
  std::string name;
  ScalarType type = ScalarType::kFloat32;
  bool is_list = false;
  ScalarType count_type = ScalarType::kUInt8;
};

struct Element {
  std::string name;
  std::uint64_t count = 0;
  std::vector<Property> properties;
  std::uint64_t line = 0;  // header line
  bool FixedSize() const {
    return std::none_of(properties.begin(), properties.end(),
                        [](const Property& p) { return p.is_list; });
  }
  std::uint64_t RecordSize() const {
    std::uint64_t size = 0;
    for (const Property& p : properties) size += ScalarTypeSize(p.type);
    return size;
  }
};

struct Header {
  Encoding encoding = Encoding::kAscii;
  std::vector<Element> elements;
  std::vector<std::string> comments;
  std::vector<std::string> obj_info;
  std::size_t body_offset = 0;
  std::uint64_t body_line = 0;  // line number of the first body line (ascii)
};

bool ParsePlyType(std::string_view word, ScalarType* type) {
  struct Alias {
    std::string_view name;
    ScalarType type;
  };
  static constexpr Alias kAliases[] = {
      {"char", ScalarType::kInt8},      {"int8", ScalarType::kInt8},
      {"uchar", ScalarType::kUInt8},    {"uint8", ScalarType::kUInt8},
      {"short", ScalarType::kInt16},    {"int16", ScalarType::kInt16},
      {"ushort", ScalarType::kUInt16},  {"uint16", ScalarType::kUInt16},
      {"int", ScalarType::kInt32},      {"int32", ScalarType::kInt32},
      {"uint", ScalarType::kUInt32},    {"uint32", ScalarType::kUInt32},
      {"int64", ScalarType::kInt64},    {"uint64", ScalarType::kUInt64},
      {"float", ScalarType::kFloat32},  {"float32", ScalarType::kFloat32},
      {"double", ScalarType::kFloat64}, {"float64", ScalarType::kFloat64},
  };
  for (const Alias& alias : kAliases) {
    if (alias.name == word) {
      *type = alias.type;
      return true;
    }
  }
  return false;
}

std::string_view PlyTypeName(ScalarType type) {
  switch (type) {
    case ScalarType::kInt8:
      return "char";
    case ScalarType::kUInt8:
      return "uchar";
    case ScalarType::kInt16:
      return "short";
    case ScalarType::kUInt16:
      return "ushort";
    case ScalarType::kInt32:
      return "int";
    case ScalarType::kUInt32:
      return "uint";
    case ScalarType::kInt64:
      return "int64";
    case ScalarType::kUInt64:
      return "uint64";
    case ScalarType::kFloat32:
      return "float";
    case ScalarType::kFloat64:
      return "double";
  }
  return "float";
}

bool ParseCount(std::string_view word, std::uint64_t* count) {
  if (word.empty() || word.size() > 19) return false;
  std::uint64_t value = 0;
  for (char c : word) {
    if (c < '0' || c > '9') return false;
    value = value * 10 + (c - '0');
  }
  *count = value;
  return true;
}

absl::StatusOr<Header> ParseHeader(const ReadContext& ctx) {
  Header header;
  std::size_t pos = 0;
  std::string_view line;
  std::uint64_t line_no = 1;
  if (!ReadHeaderLine(ctx.bytes, &pos, &line, 16) || line != "ply") {
    return ErrorAtByte(ctx.name, 0, "not a PLY file (missing 'ply' magic line)");
  }
  bool have_format = false;
  constexpr std::size_t kMaxHeader = 1 << 20;
  while (true) {
    const std::size_t line_start = pos;
    ++line_no;
    if (pos > kMaxHeader || !ReadHeaderLine(ctx.bytes, &pos, &line)) {
      return ErrorAtByte(ctx.name, line_start,
                         absl::StrCat("header has no 'end_header' line (line ", line_no, ")"));
    }
    const auto words = SplitWords(line);
    if (words.empty()) continue;
    const std::string_view key = words[0];
    auto bad = [&](std::string_view what) {
      return ErrorAtLine(ctx.name, line_no,
                         absl::StrCat(AbslView(what), ": '", AbslView(line.substr(0, 80)), "'"));
    };
    if (key == "end_header") break;
    if (key == "comment") {
      header.comments.emplace_back(line.size() > 8 ? line.substr(8) : std::string_view());
    } else if (key == "obj_info") {
      header.obj_info.emplace_back(line.size() > 9 ? line.substr(9) : std::string_view());
    } else if (key == "format") {
      if (words.size() < 2) return bad("format line without an encoding");
      if (words[1] == "ascii") {
        header.encoding = Encoding::kAscii;
      } else if (words[1] == "binary_little_endian") {
        header.encoding = Encoding::kBinaryLittle;
      } else if (words[1] == "binary_big_endian") {
        header.encoding = Encoding::kBinaryBig;
      } else {
        return bad("unknown PLY encoding");
      }
      have_format = true;
    } else if (key == "element") {
      Element element;
      if (words.size() != 3 || !ParseCount(words[2], &element.count)) {
        return bad("malformed element line (want 'element <name> <count>')");
      }
      element.name = std::string(words[1]);
      element.line = line_no;
      header.elements.push_back(std::move(element));
    } else if (key == "property") {
      if (header.elements.empty()) return bad("property before any element");
      Property property;
      if (words.size() == 3) {
        if (!ParsePlyType(words[1], &property.type)) return bad("unknown property type");
        property.name = std::string(words[2]);
      } else if (words.size() == 5 && words[1] == "list") {
        property.is_list = true;
        if (!ParsePlyType(words[2], &property.count_type) || !IsIntegerType(property.count_type)) {
          return bad("unknown or non-integer list count type");
        }
        if (!ParsePlyType(words[3], &property.type)) return bad("unknown list item type");
        property.name = std::string(words[4]);
      } else {
        return bad("malformed property line");
      }
      for (const Property& existing : header.elements.back().properties) {
        if (existing.name == property.name) return bad("duplicate property");
      }
      header.elements.back().properties.push_back(std::move(property));
    } else {
      return bad("unknown header keyword");
    }
  }
  if (!have_format) return ErrorAtByte(ctx.name, 0, "header has no 'format' line");
  header.body_offset = pos;
  header.body_line = line_no + 1;
  return header;
}

// Where one vertex property goes.
enum class Target : std::uint8_t {
  kX,
  kY,
  kZ,
  kNx,
  kNy,
  kNz,
  kRed,
  kGreen,
  kBlue,
  kAlpha,
  kRadius,
  kAttribute,
  kSkip
};

struct Op {
  Target target = Target::kSkip;
  ScalarType type = ScalarType::kFloat32;
  std::uint32_t offset = 0;  // within a fixed-size record
  int attribute = -1;
};

std::uint8_t ColorFromValue(ScalarType type, double v) {
  if (type == ScalarType::kUInt8) return static_cast<std::uint8_t>(v);
  if (type == ScalarType::kUInt16) return static_cast<std::uint8_t>(static_cast<unsigned>(v) >> 8);
  if (!(v > 0.0)) return 0;
  if (v >= 1.0) return 255;
  return static_cast<std::uint8_t>(std::lround(v * 255.0));
}

double ValueFromColor(ScalarType type, std::uint8_t c) {
  if (type == ScalarType::kUInt8) return c;
  if (type == ScalarType::kUInt16) return c * 257.0;
  return c / 255.0;
}

// Decides the target of every vertex property; fills builder columns and metadata.
absl::StatusOr<std::vector<Op>> PlanVertex(const ReadContext& ctx, const Element& vertex,
                                           PointBuilder* builder) {
  std::vector<Op> ops(vertex.properties.size());
  auto find = [&](std::string_view name) -> int {
    for (std::size_t i = 0; i < vertex.properties.size(); ++i) {
      if (!vertex.properties[i].is_list && vertex.properties[i].name == name) {
        return static_cast<int>(i);
      }
    }
    return -1;
  };
  const int ix = find("x"), iy = find("y"), iz = find("z");
  if (ix < 0 || iy < 0 || iz < 0) {
    return ErrorAtLine(ctx.name, vertex.line, "vertex element lacks an x, y or z property");
  }
  ops[ix].target = Target::kX;
  ops[iy].target = Target::kY;
  ops[iz].target = Target::kZ;
  builder->metadata["ply.position_type"] = std::string(ScalarTypeName(vertex.properties[ix].type));
  int inx = find("nx"), iny = find("ny"), inz = find("nz");
  if (inx < 0 || iny < 0 || inz < 0) {
    inx = find("normal_x"), iny = find("normal_y"), inz = find("normal_z");
  }
  if (inx >= 0 && iny >= 0 && inz >= 0) {
    ops[inx].target = Target::kNx;
    ops[iny].target = Target::kNy;
    ops[inz].target = Target::kNz;
    builder->has_normals = true;
  }
  const int ir = find("red"), ig = find("green"), ib = find("blue"), ia = find("alpha");
  if (ir >= 0 && ig >= 0 && ib >= 0) {
    const ScalarType type = vertex.properties[ir].type;
    const bool same = vertex.properties[ig].type == type && vertex.properties[ib].type == type;
    const bool usable =
        type == ScalarType::kUInt8 || type == ScalarType::kFloat32 || type == ScalarType::kFloat64;
    if (same && type == ScalarType::kUInt16) {
      // 16-bit colour: kept as uint16 attributes red green blue (alpha), the colour column
      // derived from them once every vertex is read (see WideColor).
      builder->metadata["ply.color_type"] = std::string(ScalarTypeName(type));
    } else if (usable && same) {
      ops[ir].target = Target::kRed;
      ops[ig].target = Target::kGreen;
      ops[ib].target = Target::kBlue;
      builder->has_colors = true;
      builder->metadata["ply.color_type"] = std::string(ScalarTypeName(type));
      if (ia >= 0 && vertex.properties[ia].type == type) {
        ops[ia].target = Target::kAlpha;
        builder->metadata["ply.color_alpha"] = "1";
      }
    }
  }
  const int irad = find("radius");
  if (irad >= 0) {
    ops[irad].target = Target::kRadius;
    builder->has_radii = true;
  }
  std::uint32_t offset = 0;
  int extra = 0;
  for (std::size_t i = 0; i < vertex.properties.size(); ++i) {
    const Property& p = vertex.properties[i];
    ops[i].type = p.type;
    ops[i].offset = offset;
    offset += ScalarTypeSize(p.type);
    if (p.is_list) {
      ops[i].target = Target::kSkip;
      continue;
    }
    if (ops[i].target != Target::kSkip) continue;
    if (++extra > ctx.options->limits.max_attributes) {
      if (absl::Status s = CheckAttributeCount(ctx, extra); !s.ok()) return s;
    }
    ops[i].target = Target::kAttribute;
    if (absl::Status s = builder->AddAttribute(ctx.name, {p.name, p.type}, &ops[i].attribute);
        !s.ok()) {
      return ErrorAtLine(ctx.name, vertex.line, std::string(s.message()));
    }
  }
  return ops;
}

// Accumulates one vertex from decoded values; shared by the ascii and binary paths.
struct VertexSink {
  PointBuilder* b;
  double xyz[3] = {0, 0, 0};
  float normal[3] = {0, 0, 0};
  double rgba[4] = {0, 0, 0, 255};
  float radius = 0;
  ScalarType color_type = ScalarType::kUInt8;
  bool has_alpha = false;

  void Set(const Op& op, double v) {
    switch (op.target) {
      case Target::kX:
        xyz[0] = v;
        break;
      case Target::kY:
        xyz[1] = v;
        break;
      case Target::kZ:
        xyz[2] = v;
        break;
      case Target::kNx:
        normal[0] = static_cast<float>(v);
        break;
      case Target::kNy:
        normal[1] = static_cast<float>(v);
        break;
      case Target::kNz:
        normal[2] = static_cast<float>(v);
        break;
      case Target::kRed:
        rgba[0] = v;
        break;
      case Target::kGreen:
        rgba[1] = v;
        break;
      case Target::kBlue:
        rgba[2] = v;
        break;
      case Target::kAlpha:
        rgba[3] = v;
        break;
      case Target::kRadius:
        radius = static_cast<float>(v);
        break;
      case Target::kAttribute:
        b->attributes[op.attribute].push_back(v);
        break;
      case Target::kSkip:
        break;
    }
  }
  // Commits the vertex; false (and nothing kept) when its position is not finite.
  bool Commit() {
    if (!FiniteXyz(xyz[0], xyz[1], xyz[2])) {
      for (auto& column : b->attributes) column.pop_back();
      return false;
    }
    b->xyz.insert(b->xyz.end(), xyz, xyz + 3);
    if (b->has_normals) b->normals.emplace_back(normal[0], normal[1], normal[2]);
    if (b->has_colors) {
      Rgba c;
      c.r = ColorFromValue(color_type, rgba[0]);
      c.g = ColorFromValue(color_type, rgba[1]);
      c.b = ColorFromValue(color_type, rgba[2]);
      c.a = has_alpha ? ColorFromValue(color_type, rgba[3]) : 255;
      b->colors.push_back(c);
    }
    if (b->has_radii) b->radii.push_back(radius);
    return true;
  }
};

absl::Status NonFinite(const ReadContext& ctx, std::uint64_t index, std::uint64_t where, bool ascii,
                       const double* xyz) {
  const std::string what = absl::StrCat("vertex ", index, " has a non-finite coordinate (", xyz[0],
                                        ", ", xyz[1], ", ", xyz[2], ")");
  return ascii ? ErrorAtLine(ctx.name, where, what) : ErrorAtByte(ctx.name, where, what);
}

class PlyReader {
 public:
  PlyReader(const ReadContext& ctx, const Header& header)
      : ctx_(ctx), header_(header), progress_(ctx) {}

  absl::StatusOr<PointSet> Run() {
    const Element* vertex = nullptr;
    for (const Element& e : header_.elements) {
      if (e.name == "vertex") {
        vertex = &e;
        break;
      }
    }
    if (vertex == nullptr) return ErrorAtByte(ctx_.name, 0, "no 'vertex' element");
    if (absl::Status s = CheckPointCount(ctx_, vertex->count); !s.ok()) return s;
    ctx_.report->points_in_file = vertex->count;
    absl::StatusOr<std::vector<Op>> ops = PlanVertex(ctx_, *vertex, &builder_);
    if (!ops.ok()) return ops.status();
    ops_ = std::move(*ops);
    sink_.b = &builder_;
    if (builder_.has_colors) {
      ParseScalarTypeName(builder_.metadata["ply.color_type"], &sink_.color_type);
      sink_.has_alpha = builder_.metadata.count("ply.color_alpha") > 0;
    }

    const bool ascii = header_.encoding == Encoding::kAscii;
    pos_ = header_.body_offset;
    if (ascii) {
      scanner_.emplace(ctx_.bytes.data() + pos_, ctx_.bytes.data() + ctx_.bytes.size(), pos_,
                       header_.body_line);
    }
    swap_ = (header_.encoding == Encoding::kBinaryBig) == HostIsLittleEndian() && !ascii;
    for (const Element& e : header_.elements) {
      absl::Status s;
      if (&e == vertex) {
        s = ascii ? ReadAsciiVertices(e) : ReadBinaryVertices(e);
      } else {
        s = ascii ? SkipAscii(e) : SkipBinary(e);
      }
      if (!s.ok()) return s;
    }
    WarnAboutTrailingData(ascii);
    ctx_.report->format_detail =
        ascii ? "ply ascii"
              : (header_.encoding == Encoding::kBinaryBig ? "ply binary_big_endian"
                                                          : "ply binary_little_endian");
    if (!header_.comments.empty()) {
      builder_.metadata["ply.comment"] = absl::StrJoin(header_.comments, "\n");
    }
    if (!header_.obj_info.empty()) {
      builder_.metadata["ply.obj_info"] = absl::StrJoin(header_.obj_info, "\n");
    }
    absl::StatusOr<PointSet> set;
    if (direct_.has_value()) {
      for (auto& [key, value] : builder_.metadata) direct_->metadata()[key] = value;
      set = std::move(*direct_);
    } else {
      set = FinishPoints(ctx_.name, std::move(builder_));
    }
    if (set.ok()) DeriveWideColor(&*set);
    return set;
  }

 private:
  std::uint64_t Remaining() const { return ctx_.bytes.size() - pos_; }

  // Bytes after the last element the header declares are ignored, with a warning: the header
  // may be out of step with the data (a count too small, a property missing).
  void WarnAboutTrailingData(bool ascii) {
    std::size_t end = ascii ? scanner_->offset() : pos_;
    if (ascii) {
      while (end < ctx_.bytes.size() && TextScanner::IsSpace(static_cast<char>(ctx_.bytes[end]))) {
        ++end;
      }
    }
    if (end >= ctx_.bytes.size()) return;
    ctx_.report->warnings.push_back(absl::StrCat(
        AbslView(ctx_.name), ": byte ", end, ": ", ctx_.bytes.size() - end,
        " bytes after the last element the header declares were ignored (does the header "
        "count every vertex and property?)"));
  }

  // A `ushort red green blue` file: the colour column from the 16-bit attributes.
  static void DeriveWideColor(PointSet* set) {
    auto it = set->metadata().find("ply.color_type");
    if (it == set->metadata().end() || it->second != ScalarTypeName(ScalarType::kUInt16)) return;
    if (std::optional<WideColor> wide = FindWideAttributes(*set); wide) DeriveColors(*wide, set);
  }

  absl::Status Truncated(const Element& e, std::uint64_t index, std::uint64_t need) {
    return ErrorAtByte(
        ctx_.name, pos_,
        absl::StrCat("file ends inside ", AbslView(e.name), " ", index, " of ", e.count, " (needs ",
                     need, " more bytes, ", Remaining(), " left)"));
  }

  absl::Status ReadBinaryVertices(const Element& e) {
    const bool drop = ctx_.options->drop_invalid_points;
    if (e.FixedSize()) {
      const std::uint64_t record = e.RecordSize();
      if (record == 0 || e.count > Remaining() / record) {
        return ErrorAtByte(ctx_.name, pos_,
                           absl::StrCat("header declares ", e.count, " vertices of ", record,
                                        " bytes but only ", Remaining(), " bytes follow"));
      }
      return ReadFixedVertices(e, record, drop);
    }
    // Variable-size records (a list property in the vertex element).
    if (e.count > Remaining()) {
      return ErrorAtByte(ctx_.name, pos_,
                         absl::StrCat("header declares ", e.count, " vertices but only ",
                                      Remaining(), " bytes follow"));
    }
    builder_.Reserve(std::min<std::uint64_t>(
        e.count, Remaining() / std::max<std::uint64_t>(1, e.properties.size())));
    for (std::uint64_t i = 0; i < e.count; ++i) {
      if (!progress_.Update(pos_)) return CancelledRead(ctx_.name);
      const std::uint64_t start = pos_;
      for (std::size_t k = 0; k < e.properties.size(); ++k) {
        const Property& p = e.properties[k];
        if (p.is_list) {
          if (absl::Status s = SkipBinaryList(e, i, p); !s.ok()) return s;
          continue;
        }
        const int size = ScalarTypeSize(p.type);
        if (Remaining() < static_cast<std::uint64_t>(size)) return Truncated(e, i, size);
        sink_.Set(ops_[k], LoadScalar(p.type, ctx_.bytes.data() + pos_, swap_));
        pos_ += size;
      }
      if (!sink_.Commit()) {
        if (!drop) return NonFinite(ctx_, i, start, false, sink_.xyz);
        ++ctx_.report->dropped_invalid;
      }
    }
    return absl::OkStatus();
  }

  // Fast path: every record has the same size and the bytes are known to be there. A first
  // pass finds the bounds (for the origin); the second decodes straight into the PointSet.
  absl::Status ReadFixedVertices(const Element& e, std::uint64_t record, bool drop) {
    const std::size_t n = e.count;
    const std::uint8_t* base = ctx_.bytes.data() + pos_;
    const Op* pos_ops[3] = {nullptr, nullptr, nullptr};
    for (const Op& op : ops_) {
      if (op.target == Target::kX) pos_ops[0] = &op;
      if (op.target == Target::kY) pos_ops[1] = &op;
      if (op.target == Target::kZ) pos_ops[2] = &op;
    }
    BoundsPass bounds;
    for (std::size_t i = 0; i < n; ++i) {
      const std::uint8_t* rec = base + i * record;
      double xyz[3];
      for (int k = 0; k < 3; ++k)
        xyz[k] = LoadScalar(pos_ops[k]->type, rec + pos_ops[k]->offset, swap_);
      if (FiniteXyz(xyz[0], xyz[1], xyz[2])) {
        bounds.Add(xyz);
      } else if (!drop) {
        return NonFinite(ctx_, i, pos_ + i * record, false, xyz);
      }
    }
    ctx_.report->dropped_invalid += n - bounds.valid;
    absl::StatusOr<PointSet> made = MakeDirectSet(ctx_.name, builder_, bounds);
    if (!made.ok()) return made.status();
    PointSet& set = direct_.emplace(std::move(*made));
    const Eigen::Vector3d origin = set.origin();
    const ScalarType ct = sink_.color_type;
    std::vector<Op> rest;
    for (const Op& op : ops_) {
      if (op.target != Target::kSkip && op.target != Target::kX && op.target != Target::kY &&
          op.target != Target::kZ) {
        rest.push_back(op);
      }
    }
    for (std::size_t i = 0; i < n; ++i) {
      if ((i & 0x3FFF) == 0 && !progress_.Update(pos_ + i * record)) {
        return CancelledRead(ctx_.name);
      }
      const std::uint8_t* rec = base + i * record;
      double xyz[3];
      for (int k = 0; k < 3; ++k)
        xyz[k] = LoadScalar(pos_ops[k]->type, rec + pos_ops[k]->offset, swap_);
      if (!FiniteXyz(xyz[0], xyz[1], xyz[2])) continue;
      const Slot slot = set.Add(Eigen::Vector3f(static_cast<float>(xyz[0] - origin.x()),
                                                static_cast<float>(xyz[1] - origin.y()),
                                                static_cast<float>(xyz[2] - origin.z())));
      double rgba[4] = {0, 0, 0, 255};
      for (const Op& op : rest) {
        const double v = LoadScalar(op.type, rec + op.offset, swap_);
        switch (op.target) {
          case Target::kNx:
            set.mutable_normals()[slot].x() = static_cast<float>(v);
            break;
          case Target::kNy:
            set.mutable_normals()[slot].y() = static_cast<float>(v);
            break;
          case Target::kNz:
            set.mutable_normals()[slot].z() = static_cast<float>(v);
            break;
          case Target::kRed:
            rgba[0] = v;
            break;
          case Target::kGreen:
            rgba[1] = v;
            break;
          case Target::kBlue:
            rgba[2] = v;
            break;
          case Target::kAlpha:
            rgba[3] = v;
            break;
          case Target::kRadius:
            set.mutable_radii()[slot] = static_cast<float>(v);
            break;
          case Target::kAttribute:
            set.mutable_attribute(op.attribute)[slot] = v;
            break;
          default:
            break;
        }
      }
      if (set.has_colors()) {
        Rgba& c = set.mutable_colors()[slot];
        c.r = ColorFromValue(ct, rgba[0]);
        c.g = ColorFromValue(ct, rgba[1]);
        c.b = ColorFromValue(ct, rgba[2]);
        c.a = sink_.has_alpha ? ColorFromValue(ct, rgba[3]) : 255;
      }
    }
    pos_ += n * record;
    return absl::OkStatus();
  }

  absl::Status SkipBinaryList(const Element& e, std::uint64_t index, const Property& p) {
    const int count_size = ScalarTypeSize(p.count_type);
    if (Remaining() < static_cast<std::uint64_t>(count_size))
      return Truncated(e, index, count_size);
    const double count = LoadScalar(p.count_type, ctx_.bytes.data() + pos_, swap_);
    if (count < 0) {
      return ErrorAtByte(ctx_.name, pos_,
                         absl::StrCat("negative list length in ", AbslView(e.name), " ", index));
    }
    pos_ += count_size;
    const std::uint64_t need = static_cast<std::uint64_t>(count) * ScalarTypeSize(p.type);
    if (Remaining() < need) return Truncated(e, index, need);
    pos_ += need;
    return absl::OkStatus();
  }

  absl::Status SkipBinary(const Element& e) {
    if (e.properties.empty()) return absl::OkStatus();
    if (e.FixedSize()) {
      const std::uint64_t record = e.RecordSize();
      if (e.count > Remaining() / record) {
        return ErrorAtByte(
            ctx_.name, pos_,
            absl::StrCat("header declares ", e.count, " ", AbslView(e.name), " records of ", record,
                         " bytes but only ", Remaining(), " bytes follow"));
      }
      pos_ += e.count * record;
      return absl::OkStatus();
    }
    for (std::uint64_t i = 0; i < e.count; ++i) {
      if (!progress_.Update(pos_)) return CancelledRead(ctx_.name);
      for (const Property& p : e.properties) {
        if (p.is_list) {
          if (absl::Status s = SkipBinaryList(e, i, p); !s.ok()) return s;
        } else {
          const int size = ScalarTypeSize(p.type);
          if (Remaining() < static_cast<std::uint64_t>(size)) return Truncated(e, i, size);
          pos_ += size;
        }
      }
    }
    return absl::OkStatus();
  }

  absl::Status AsciiError(const Element& e, std::uint64_t index) {
    return ErrorAtLine(
        ctx_.name, scanner_->line(),
        absl::StrCat(AbslView(e.name), " ", index, " of ", e.count, ": ", scanner_->error()));
  }

  absl::Status SkipAsciiList(const Element& e, std::uint64_t index) {
    double count;
    if (!scanner_->Next(&count)) return AsciiError(e, index);
    if (!(count >= 0) || count != std::floor(count) ||
        count > static_cast<double>(ctx_.bytes.size())) {
      return ErrorAtLine(
          ctx_.name, scanner_->line(),
          absl::StrCat("bad list length ", count, " in ", AbslView(e.name), " ", index));
    }
    for (std::uint64_t j = 0; j < static_cast<std::uint64_t>(count); ++j) {
      double v;
      if (!scanner_->Next(&v)) return AsciiError(e, index);
    }
    return absl::OkStatus();
  }

  absl::Status ReadAsciiVertices(const Element& e) {
    const std::uint64_t remaining = ctx_.bytes.size() - scanner_->offset();
    // Every value takes at least one character and one separator.
    if (e.count > 0 && e.count > (remaining + 1) / (2 * e.properties.size())) {
      return ErrorAtLine(ctx_.name, scanner_->line(),
                         absl::StrCat("header declares ", e.count, " vertices but only ", remaining,
                                      " bytes follow"));
    }
    builder_.Reserve(e.count);
    const bool drop = ctx_.options->drop_invalid_points;
    for (std::uint64_t i = 0; i < e.count; ++i) {
      if ((i & 0x3FFF) == 0 && !progress_.Update(scanner_->offset())) {
        return CancelledRead(ctx_.name);
      }
      const std::uint64_t line = scanner_->line() + 0;
      for (std::size_t k = 0; k < e.properties.size(); ++k) {
        const Property& p = e.properties[k];
        if (p.is_list) {
          if (absl::Status s = SkipAsciiList(e, i); !s.ok()) return s;
          continue;
        }
        double v;
        if (!scanner_->Next(&v)) return AsciiError(e, i);
        const Op& op = ops_[k];
        if (op.target == Target::kAttribute || op.target == Target::kRed ||
            op.target == Target::kGreen || op.target == Target::kBlue ||
            op.target == Target::kAlpha) {
          v = QuantizeToType(p.type, v);
        } else if (p.type == ScalarType::kFloat32) {
          v = static_cast<float>(v);
        }
        sink_.Set(op, v);
      }
      if (!sink_.Commit()) {
        if (!drop) return NonFinite(ctx_, i, std::max(line, scanner_->line()), true, sink_.xyz);
        ++ctx_.report->dropped_invalid;
      }
    }
    return absl::OkStatus();
  }

  absl::Status SkipAscii(const Element& e) {
    if (e.properties.empty()) return absl::OkStatus();
    for (std::uint64_t i = 0; i < e.count; ++i) {
      if ((i & 0x3FFF) == 0 && !progress_.Update(scanner_->offset())) {
        return CancelledRead(ctx_.name);
      }
      for (const Property& p : e.properties) {
        if (p.is_list) {
          if (absl::Status s = SkipAsciiList(e, i); !s.ok()) return s;
        } else {
          double v;
          if (!scanner_->Next(&v)) return AsciiError(e, i);
        }
      }
    }
    return absl::OkStatus();
  }

  const ReadContext& ctx_;
  const Header& header_;
  ReadProgress progress_;
  PointBuilder builder_;
  std::vector<Op> ops_;
  VertexSink sink_;
  std::size_t pos_ = 0;
  bool swap_ = false;
  std::optional<TextScanner> scanner_;
  std::optional<PointSet> direct_;  // set by the fixed-size binary path
};

}  // namespace

absl::StatusOr<PointSet> ReadPly(const ReadContext& ctx) {
  absl::StatusOr<Header> header = ParseHeader(ctx);
  if (!header.ok()) return header.status();
  PlyReader reader(ctx, *header);
  return reader.Run();
}

namespace {

// The colour columns a PLY writer uses: a set's 16-bit colour as `ushort`, from its wide
// attributes; otherwise the colour column as `uchar`, or as the float type it was read with.
struct PlyColor {
  bool write = false;
  ScalarType type = ScalarType::kUInt8;
  bool alpha = false;
};

PlyColor PlanColor(const PointSet& set, const WritePlan& plan, bool wide) {
  PlyColor color;
  // A 16-bit colour is written as its uint16 attributes, where they stand among the others.
  if (!set.has_colors() || wide) return color;
  color.write = true;
  const auto& meta = set.metadata();
  if (auto it = meta.find("ply.color_type"); it != meta.end()) {
    ScalarType t;
    if (ParseScalarTypeName(it->second, &t) &&
        (t == ScalarType::kUInt16 || t == ScalarType::kFloat32 || t == ScalarType::kFloat64)) {
      color.type = t;
    }
  }
  color.alpha = meta.count("ply.color_alpha") > 0;
  for (std::size_t i = 0; i < plan.slots.size() && !color.alpha; ++i) {
    color.alpha = set.colors()[plan.slots[i]].a != 255;
  }
  return color;
}

std::string PlyHeader(const PointSet& set, const WritePlan& plan, ScalarType position_type,
                      const PlyColor& color, bool binary) {
  const auto& meta = set.metadata();
  std::string out = "ply\n";
  absl::StrAppend(&out, "format ", binary ? "binary_little_endian" : "ascii", " 1.0\n");
  auto append_lines = [&](std::string_view key, std::string_view prefix) {
    auto it = meta.find(std::string(key));
    if (it == meta.end()) return;
    for (absl::string_view line : absl::StrSplit(absl::string_view(it->second), '\n')) {
      if (line.find('\r') != absl::string_view::npos) continue;
      absl::StrAppend(&out, AbslView(prefix), " ", line, "\n");
    }
  };
  append_lines("ply.comment", "comment");
  append_lines("ply.obj_info", "obj_info");
  absl::StrAppend(&out, "element vertex ", plan.slots.size(), "\n");
  auto property = [&](ScalarType type, std::string_view name) {
    absl::StrAppend(&out, "property ", AbslView(PlyTypeName(type)), " ", AbslView(name), "\n");
  };
  for (const char* axis : {"x", "y", "z"}) property(position_type, axis);
  if (set.has_normals()) {
    for (const char* axis : {"nx", "ny", "nz"}) property(ScalarType::kFloat32, axis);
  }
  if (color.write) {
    for (const char* channel : {"red", "green", "blue"}) property(color.type, channel);
    if (color.alpha) property(color.type, "alpha");
  }
  if (set.has_radii()) property(ScalarType::kFloat32, "radius");
  for (std::size_t i = 0; i < plan.attributes.size(); ++i) {
    property(set.attributes()[plan.attributes[i]].type, plan.attribute_names[i]);
  }
  out += "end_header\n";
  return out;
}

// The colour channels of one point in the file's type.
std::array<double, 4> ColorValues(const PointSet& set, const PlyColor& color, Slot s) {
  const Rgba c = set.colors()[s];
  return {ValueFromColor(color.type, c.r), ValueFromColor(color.type, c.g),
          ValueFromColor(color.type, c.b), ValueFromColor(color.type, c.a)};
}

}  // namespace

absl::StatusOr<std::string> WritePly(const PointSet& set, bool binary,
                                     const Interrupter* interrupter) {
  for (const AttributeSpec& spec : set.attributes()) {
    if (spec.name.empty() || spec.name.find_first_of(" \t\r\n") != std::string::npos) {
      return absl::InvalidArgumentError(
          absl::StrCat("attribute name '", spec.name, "' cannot be written to PLY"));
    }
  }
  // A 16-bit colour (WideColor) goes out as `ushort red green blue` from its attributes, in
  // their place among the attributes, so that it reads back into the same schema and order.
  const bool wide = FindWideColor(set).has_value();
  std::vector<std::string> taken = {"x", "y", "z", "nx", "ny", "nz", "radius"};
  if (!wide) taken.insert(taken.end(), {"red", "green", "blue", "alpha"});
  const WritePlan plan = PlanWrite(set, taken, /*fold_case=*/false, /*wide_as_color=*/false);
  std::optional<ScalarType> source_type;
  if (auto it = set.metadata().find("ply.position_type"); it != set.metadata().end()) {
    ScalarType t;
    if (ParseScalarTypeName(it->second, &t)) source_type = t;
  }
  const ScalarType position_type = PositionType(plan, source_type);
  const PlyColor color = PlanColor(set, plan, wide);
  std::string out = PlyHeader(set, plan, position_type, color, binary);

  const int pos_size = ScalarTypeSize(position_type);
  const int color_size = ScalarTypeSize(color.type);
  const int channels = color.alpha ? 4 : 3;
  std::size_t record = 3 * pos_size;
  if (set.has_normals()) record += 12;
  if (color.write) record += channels * color_size;
  if (set.has_radii()) record += 4;
  for (int a : plan.attributes) record += ScalarTypeSize(set.attributes()[a].type);

  const std::vector<Slot>& slots = plan.slots;
  const bool float_local =
      position_type == ScalarType::kFloat32 && set.origin().isZero() && !plan.las_grid.has_value();
  WriteProgress progress(interrupter, slots.size());
  if (binary) {
    const std::size_t header_size = out.size();
    out.resize(header_size + record * slots.size());
    std::uint8_t* dst = reinterpret_cast<std::uint8_t*>(out.data()) + header_size;
    for (std::size_t i = 0; i < slots.size(); ++i) {
      if (!progress.Update(i)) return absl::CancelledError("write cancelled");
      const Slot s = slots[i];
      if (float_local) {
        std::memcpy(dst, set.positions()[s].data(), 12);  // world == local, float32 already
        dst += 12;
      } else {
        const Eigen::Vector3d w = plan.World(s);
        for (int k = 0; k < 3; ++k) {
          StoreScalar(position_type, w[k], dst);
          dst += pos_size;
        }
      }
      if (set.has_normals()) {
        std::memcpy(dst, set.normals()[s].data(), 12);
        dst += 12;
      }
      if (color.write) {
        const std::array<double, 4> values = ColorValues(set, color, s);
        for (int k = 0; k < channels; ++k) {
          StoreScalar(color.type, values[k], dst);
          dst += color_size;
        }
      }
      dst = StoreRadiusAndAttributes(plan, s, dst);
    }
    ReportProgress(interrupter, "write", 1.0);
    return out;
  }
  out.reserve(out.size() + slots.size() * (record * 3 + 8));
  for (std::size_t i = 0; i < slots.size(); ++i) {
    if (!progress.Update(i)) return absl::CancelledError("write cancelled");
    const Slot s = slots[i];
    const Eigen::Vector3d w = plan.World(s);
    for (int k = 0; k < 3; ++k) {
      if (k > 0) out += ' ';
      AppendNumber(position_type, w[k], &out);
    }
    if (set.has_normals()) {
      for (int k = 0; k < 3; ++k) {
        out += ' ';
        AppendFloat(set.normals()[s][k], &out);
      }
    }
    if (color.write) {
      const std::array<double, 4> values = ColorValues(set, color, s);
      for (int k = 0; k < channels; ++k) {
        out += ' ';
        AppendNumber(color.type, values[k], &out);
      }
    }
    AppendRadiusAndAttributes(plan, s, &out);
    out += '\n';
  }
  ReportProgress(interrupter, "write", 1.0);
  return out;
}

}  // namespace scanclean::io_internal
