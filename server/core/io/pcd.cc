#include "server/core/io/pcd.h"

#include <lzf.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <optional>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "server/core/status_util.h"

namespace scanclean::io_internal {
namespace {

enum class DataKind { kAscii, kBinary, kBinaryCompressed };

struct Field {
  std::string name;
  int size = 4;
  char type = 'F';
  std::uint64_t count = 1;
  ScalarType scalar = ScalarType::kFloat32;
};

struct Header {
  std::vector<Field> fields;
  std::uint64_t width = 0;
  std::uint64_t height = 1;
  std::uint64_t points = 0;
  bool have_width = false;
  bool have_points = false;
  std::string viewpoint;
  DataKind data = DataKind::kAscii;
  std::size_t body_offset = 0;
  std::uint64_t body_line = 0;
  std::string version;
};

bool ToScalar(char type, int size, ScalarType* out) {
  switch (type) {
    case 'F':
      if (size == 4)
        *out = ScalarType::kFloat32;
      else if (size == 8)
        *out = ScalarType::kFloat64;
      else
        return false;
      return true;
    case 'I':
      if (size == 1)
        *out = ScalarType::kInt8;
      else if (size == 2)
        *out = ScalarType::kInt16;
      else if (size == 4)
        *out = ScalarType::kInt32;
      else if (size == 8)
        *out = ScalarType::kInt64;
      else
        return false;
      return true;
    case 'U':
      if (size == 1)
        *out = ScalarType::kUInt8;
      else if (size == 2)
        *out = ScalarType::kUInt16;
      else if (size == 4)
        *out = ScalarType::kUInt32;
      else if (size == 8)
        *out = ScalarType::kUInt64;
      else
        return false;
      return true;
    default:
      return false;
  }
}

void FromScalar(ScalarType type, char* letter, int* size) {
  *size = ScalarTypeSize(type);
  switch (type) {
    case ScalarType::kFloat32:
    case ScalarType::kFloat64:
      *letter = 'F';
      break;
    case ScalarType::kInt8:
    case ScalarType::kInt16:
    case ScalarType::kInt32:
    case ScalarType::kInt64:
      *letter = 'I';
      break;
    default:
      *letter = 'U';
      break;
  }
}

bool ParseUint(std::string_view word, std::uint64_t* value) {
  if (word.empty() || word.size() > 19) return false;
  std::uint64_t v = 0;
  for (char c : word) {
    if (c < '0' || c > '9') return false;
    v = v * 10 + (c - '0');
  }
  *value = v;
  return true;
}

absl::StatusOr<Header> ParseHeader(const ReadContext& ctx) {
  Header h;
  std::size_t pos = 0;
  std::uint64_t line_no = 0;
  std::vector<std::string_view> sizes, types, counts;
  bool have_fields = false;
  constexpr std::size_t kMaxHeader = 1 << 20;
  while (true) {
    const std::size_t line_start = pos;
    ++line_no;
    std::string_view line;
    if (pos > kMaxHeader || !ReadHeaderLine(ctx.bytes, &pos, &line)) {
      return ErrorAtByte(ctx.name, line_start,
                         absl::StrCat("header has no DATA line (line ", line_no, ")"));
    }
    const auto words = SplitWords(line);
    if (words.empty() || words[0][0] == '#') continue;
    auto bad = [&](std::string_view what) {
      return ErrorAtLine(ctx.name, line_no,
                         absl::StrCat(AbslView(what), ": '", AbslView(line.substr(0, 80)), "'"));
    };
    const std::string_view key = words[0];
    std::vector<std::string_view> rest(words.begin() + 1, words.end());
    if (key == "VERSION") {
      if (!rest.empty()) h.version = std::string(rest[0]);
    } else if (key == "FIELDS" || key == "COLUMNS") {
      if (rest.empty()) return bad("no fields");
      for (std::string_view name : rest) h.fields.push_back(Field{std::string(name)});
      have_fields = true;
    } else if (key == "SIZE") {
      sizes = rest;
    } else if (key == "TYPE") {
      types = rest;
    } else if (key == "COUNT") {
      counts = rest;
    } else if (key == "WIDTH") {
      if (rest.size() != 1 || !ParseUint(rest[0], &h.width)) return bad("bad WIDTH");
      h.have_width = true;
    } else if (key == "HEIGHT") {
      if (rest.size() != 1 || !ParseUint(rest[0], &h.height)) return bad("bad HEIGHT");
    } else if (key == "POINTS") {
      if (rest.size() != 1 || !ParseUint(rest[0], &h.points)) return bad("bad POINTS");
      h.have_points = true;
    } else if (key == "VIEWPOINT") {
      h.viewpoint.clear();
      for (std::string_view w : rest) {
        if (!h.viewpoint.empty()) h.viewpoint += ' ';
        h.viewpoint.append(w);
      }
    } else if (key == "DATA") {
      if (rest.size() != 1) return bad("bad DATA line");
      if (rest[0] == "ascii") {
        h.data = DataKind::kAscii;
      } else if (rest[0] == "binary") {
        h.data = DataKind::kBinary;
      } else if (rest[0] == "binary_compressed") {
        h.data = DataKind::kBinaryCompressed;
      } else {
        return bad("unknown DATA kind");
      }
      h.body_offset = pos;
      h.body_line = line_no + 1;
      break;
    } else {
      return bad("unknown header keyword");
    }
    if (h.fields.size() > 4096) return bad("too many fields");
  }
  if (!have_fields) return ErrorAtByte(ctx.name, 0, "header has no FIELDS line");
  const std::size_t n = h.fields.size();
  if (sizes.size() != n || types.size() != n || (!counts.empty() && counts.size() != n)) {
    return ErrorAtByte(ctx.name, 0,
                       absl::StrCat("FIELDS names ", n, " fields but SIZE has ", sizes.size(),
                                    ", TYPE ", types.size(), " and COUNT ", counts.size()));
  }
  for (std::size_t i = 0; i < n; ++i) {
    Field& f = h.fields[i];
    std::uint64_t size = 0;
    if (!ParseUint(sizes[i], &size) || types[i].size() != 1 ||
        !ToScalar(types[i][0], static_cast<int>(std::min<std::uint64_t>(size, 64)), &f.scalar)) {
      return ErrorAtByte(ctx.name, 0,
                         absl::StrCat("field '", f.name, "' has unknown type ", AbslView(types[i]),
                                      " of size ", AbslView(sizes[i])));
    }
    f.size = static_cast<int>(size);
    f.type = types[i][0];
    if (!counts.empty() && (!ParseUint(counts[i], &f.count) || f.count == 0 || f.count > 4096)) {
      return ErrorAtByte(
          ctx.name, 0, absl::StrCat("field '", f.name, "' has a bad COUNT ", AbslView(counts[i])));
    }
  }
  if (h.height == 0 && h.width != 0) return ErrorAtByte(ctx.name, 0, "HEIGHT is 0");
  if (h.width > (1ull << 32) || h.height > (1ull << 32)) {
    return ErrorAtByte(ctx.name, 0, "WIDTH or HEIGHT is absurdly large");
  }
  if (!h.have_points) {
    h.points = h.width * h.height;
  } else if (h.have_width && h.width * h.height != h.points) {
    return ErrorAtByte(
        ctx.name, 0,
        absl::StrCat("WIDTH ", h.width, " x HEIGHT ", h.height, " is not POINTS ", h.points));
  }
  return h;
}

enum class Target : std::uint8_t { kX, kY, kZ, kNx, kNy, kNz, kColor, kRadius, kAttribute, kSkip };

struct Op {
  Target target = Target::kSkip;
  ScalarType type = ScalarType::kFloat32;
  char letter = 'F';
  std::uint64_t base = 0;    // byte offset of point 0's value
  std::uint64_t stride = 0;  // bytes between consecutive points' values
  int attribute = -1;
};

class PcdReader {
 public:
  PcdReader(const ReadContext& ctx, const Header& h) : ctx_(ctx), h_(h), progress_(ctx) {}

  absl::StatusOr<PointSet> Run() {
    if (absl::Status s = CheckPointCount(ctx_, h_.points); !s.ok()) return s;
    ctx_.report->points_in_file = h_.points;
    if (absl::Status s = Plan(); !s.ok()) return s;
    const std::uint64_t remaining = ctx_.bytes.size() - h_.body_offset;
    const std::uint8_t* body = ctx_.bytes.data() + h_.body_offset;
    absl::Status status;
    switch (h_.data) {
      case DataKind::kAscii:
        ctx_.report->format_detail = "pcd ascii";
        status = ReadAscii();
        break;
      case DataKind::kBinary: {
        ctx_.report->format_detail = "pcd binary";
        if (record_ > 0 && h_.points > remaining / record_) {
          return ErrorAtByte(ctx_.name, h_.body_offset,
                             absl::StrCat("header declares ", h_.points, " points of ", record_,
                                          " bytes but only ", remaining, " bytes follow"));
        }
        SetLayout(/*field_major=*/false);
        status = Decode(body);
        if (const std::uint64_t extra = remaining - h_.points * record_; extra > 0) {
          ctx_.report->warnings.push_back(absl::StrCat(
              AbslView(ctx_.name), ": byte ", h_.body_offset + h_.points * record_, ": ", extra,
              " bytes after the ", h_.points, " points the header declares were ignored"));
        }
        break;
      }
      case DataKind::kBinaryCompressed: {
        ctx_.report->format_detail = "pcd binary_compressed";
        std::vector<std::uint8_t> raw;
        if (absl::Status s = Decompress(body, remaining, &raw); !s.ok()) return s;
        SetLayout(/*field_major=*/true);
        status = Decode(raw.data());
        break;
      }
    }
    if (!status.ok()) return status;
    builder_.metadata["pcd.data"] =
        h_.data == DataKind::kAscii
            ? "ascii"
            : (h_.data == DataKind::kBinary ? "binary" : "binary_compressed");
    if (!h_.viewpoint.empty()) builder_.metadata["pcd.viewpoint"] = h_.viewpoint;
    builder_.metadata["pcd.width"] = absl::StrCat(h_.width);
    builder_.metadata["pcd.height"] = absl::StrCat(h_.height);
    absl::StatusOr<PointSet> set;
    if (direct_.has_value()) {
      for (auto& [key, value] : builder_.metadata) direct_->metadata()[key] = value;
      set = std::move(*direct_);
    } else {
      set = FinishPoints(ctx_.name, std::move(builder_));
    }
    if (set.ok() && !set->has_colors()) {
      // No packed colour but 16-bit red green blue fields: the colour column from them.
      if (std::optional<WideColor> wide = FindWideAttributes(*set); wide)
        DeriveColors(*wide, &*set);
    }
    return set;
  }

 private:
  absl::Status Plan() {
    auto find = [&](std::string_view name) -> int {
      for (std::size_t i = 0; i < h_.fields.size(); ++i) {
        if (h_.fields[i].name == name && h_.fields[i].count == 1) return static_cast<int>(i);
      }
      return -1;
    };
    const int ix = find("x"), iy = find("y"), iz = find("z");
    if (ix < 0 || iy < 0 || iz < 0) {
      return ErrorAtByte(ctx_.name, 0, "FIELDS lacks x, y or z");
    }
    std::vector<Target> targets(h_.fields.size(), Target::kAttribute);
    targets[ix] = Target::kX;
    targets[iy] = Target::kY;
    targets[iz] = Target::kZ;
    builder_.metadata["pcd.position_type"] =
        absl::StrCat(std::string(1, h_.fields[ix].type), h_.fields[ix].size);
    const int inx = find("normal_x"), iny = find("normal_y"), inz = find("normal_z");
    if (inx >= 0 && iny >= 0 && inz >= 0) {
      targets[inx] = Target::kNx;
      targets[iny] = Target::kNy;
      targets[inz] = Target::kNz;
      builder_.has_normals = true;
    }
    for (std::string_view name : {"rgba", "rgb"}) {
      const int ic = find(name);
      if (ic >= 0 && h_.fields[ic].size == 4 && h_.fields[ic].type != 'I') {
        targets[ic] = Target::kColor;
        builder_.has_colors = true;
        color_has_alpha_ = name == "rgba";
        builder_.metadata["pcd.color_field"] = std::string(name);
        builder_.metadata["pcd.color_type"] = std::string(1, h_.fields[ic].type);
        break;
      }
    }
    const int irad = find("radius");
    if (irad >= 0) {
      targets[irad] = Target::kRadius;
      builder_.has_radii = true;
    }
    std::size_t extra = 0;
    for (std::size_t i = 0; i < h_.fields.size(); ++i) {
      const Field& f = h_.fields[i];
      for (std::uint64_t j = 0; j < f.count; ++j) {
        Op op;
        op.target = targets[i];
        op.type = f.scalar;
        op.letter = f.type;
        if (f.name == "_") op.target = Target::kSkip;
        if (op.target == Target::kAttribute) {
          if (absl::Status s = CheckAttributeCount(ctx_, ++extra); !s.ok()) return s;
          const std::string name = f.count > 1 ? absl::StrCat(f.name, "_", j) : std::string(f.name);
          if (absl::Status s = builder_.AddAttribute(ctx_.name, {name, f.scalar}, &op.attribute);
              !s.ok()) {
            return s;
          }
        }
        ops_.push_back(op);
      }
      record_ += static_cast<std::uint64_t>(f.size) * f.count;
    }
    return absl::OkStatus();
  }

  void SetLayout(bool field_major) {
    std::size_t k = 0;
    std::uint64_t offset = 0;
    for (const Field& f : h_.fields) {
      for (std::uint64_t j = 0; j < f.count; ++j, ++k) {
        if (field_major) {
          ops_[k].base = offset * h_.points + j * f.size;
          ops_[k].stride = f.size * f.count;
        } else {
          ops_[k].base = offset + j * f.size;
          ops_[k].stride = record_;
        }
      }
      offset += f.size * f.count;
    }
  }

  absl::Status Decompress(const std::uint8_t* body, std::uint64_t remaining,
                          std::vector<std::uint8_t>* raw) {
    if (remaining < 8) {
      return ErrorAtByte(ctx_.name, h_.body_offset, "file ends before the compressed block sizes");
    }
    const std::uint32_t packed = LoadLE<std::uint32_t>(body);
    const std::uint32_t unpacked = LoadLE<std::uint32_t>(body + 4);
    const std::uint64_t expected = h_.points * record_;
    if (packed > remaining - 8) {
      return ErrorAtByte(ctx_.name, h_.body_offset,
                         absl::StrCat("compressed block of ", packed, " bytes but only ",
                                      remaining - 8, " bytes follow"));
    }
    if (unpacked != expected) {
      return ErrorAtByte(ctx_.name, h_.body_offset + 4,
                         absl::StrCat("uncompressed size ", unpacked, " is not POINTS x record (",
                                      h_.points, " x ", record_, " = ", expected, ")"));
    }
    // LZF expands at most ~88x (a 3-byte back reference yields 264 bytes).
    if (unpacked > static_cast<std::uint64_t>(packed) * 90 + 64) {
      return ErrorAtByte(ctx_.name, h_.body_offset + 4,
                         absl::StrCat("uncompressed size ", unpacked, " cannot come from ", packed,
                                      " compressed bytes"));
    }
    if (unpacked > ctx_.options->limits.max_bytes) {
      return LimitError(ctx_.name,
                        absl::StrCat("uncompressed size ", unpacked, " exceeds the byte limit"));
    }
    if (unpacked == 0) return absl::OkStatus();
    raw->resize(unpacked);
    const unsigned int got = lzf_decompress(body + 8, packed, raw->data(), unpacked);
    if (got != unpacked) {
      return ErrorAtByte(
          ctx_.name, h_.body_offset + 8,
          absl::StrCat("corrupt LZF data (decoded ", got, " of ", unpacked, " bytes)"));
    }
    return absl::OkStatus();
  }

  Rgba ColorFromBits(std::uint32_t bits) const {
    Rgba c;
    c.r = (bits >> 16) & 0xFF;
    c.g = (bits >> 8) & 0xFF;
    c.b = bits & 0xFF;
    c.a = color_has_alpha_ ? static_cast<std::uint8_t>(bits >> 24) : 255;
    return c;
  }

  // Binary (point- or field-major, per the ops' base/stride): a bounds pass for the origin,
  // then a decoding pass straight into the PointSet.
  absl::Status Decode(const std::uint8_t* data) {
    const std::size_t n = h_.points;
    const Op* pos_ops[3] = {nullptr, nullptr, nullptr};
    std::vector<Op> rest;
    for (const Op& op : ops_) {
      if (op.target == Target::kX)
        pos_ops[0] = &op;
      else if (op.target == Target::kY)
        pos_ops[1] = &op;
      else if (op.target == Target::kZ)
        pos_ops[2] = &op;
      else if (op.target != Target::kSkip)
        rest.push_back(op);
    }
    auto load_xyz = [&](std::size_t i, double* xyz) {
      for (int k = 0; k < 3; ++k) {
        xyz[k] =
            LoadScalar(pos_ops[k]->type, data + pos_ops[k]->base + i * pos_ops[k]->stride, false);
      }
    };
    BoundsPass bounds;
    for (std::size_t i = 0; i < n; ++i) {
      double xyz[3];
      load_xyz(i, xyz);
      if (FiniteXyz(xyz[0], xyz[1], xyz[2])) bounds.Add(xyz);
    }
    ctx_.report->dropped_invalid += n - bounds.valid;
    absl::StatusOr<PointSet> made = MakeDirectSet(ctx_.name, builder_, bounds);
    if (!made.ok()) return made.status();
    PointSet& set = direct_.emplace(std::move(*made));
    const Eigen::Vector3d origin = set.origin();
    for (std::size_t i = 0; i < n; ++i) {
      if ((i & 0x3FFF) == 0 && !progress_.Update(h_.body_offset + i * record_)) {
        return CancelledRead(ctx_.name);
      }
      double xyz[3];
      load_xyz(i, xyz);
      if (!FiniteXyz(xyz[0], xyz[1], xyz[2])) continue;
      const Slot slot = set.Add(Eigen::Vector3f(static_cast<float>(xyz[0] - origin.x()),
                                                static_cast<float>(xyz[1] - origin.y()),
                                                static_cast<float>(xyz[2] - origin.z())));
      for (const Op& op : rest) {
        const std::uint8_t* p = data + op.base + i * op.stride;
        switch (op.target) {
          case Target::kNx:
            set.mutable_normals()[slot].x() = LoadScalar(op.type, p, false);
            break;
          case Target::kNy:
            set.mutable_normals()[slot].y() = LoadScalar(op.type, p, false);
            break;
          case Target::kNz:
            set.mutable_normals()[slot].z() = LoadScalar(op.type, p, false);
            break;
          case Target::kColor:
            set.mutable_colors()[slot] = ColorFromBits(LoadLE<std::uint32_t>(p));
            break;
          case Target::kRadius:
            set.mutable_radii()[slot] = LoadScalar(op.type, p, false);
            break;
          case Target::kAttribute:
            set.mutable_attribute(op.attribute)[slot] = LoadScalar(op.type, p, false);
            break;
          default:
            break;
        }
      }
    }
    return absl::OkStatus();
  }

  absl::Status ReadAscii() {
    const std::uint64_t remaining = ctx_.bytes.size() - h_.body_offset;
    if (!ops_.empty() && h_.points > (remaining + 1) / (2 * ops_.size())) {
      return ErrorAtLine(ctx_.name, h_.body_line,
                         absl::StrCat("header declares ", h_.points, " points of ", ops_.size(),
                                      " values but only ", remaining, " bytes follow"));
    }
    TextScanner scanner(ctx_.bytes.data() + h_.body_offset, ctx_.bytes.data() + ctx_.bytes.size(),
                        h_.body_offset, h_.body_line);
    builder_.Reserve(h_.points);
    for (std::uint64_t i = 0; i < h_.points; ++i) {
      if ((i & 0x3FFF) == 0 && !progress_.Update(scanner.offset())) {
        return CancelledRead(ctx_.name);
      }
      double xyz[3] = {0, 0, 0};
      Eigen::Vector3f normal = Eigen::Vector3f::Zero();
      Rgba color;
      float radius = 0;
      for (const Op& op : ops_) {
        double v;
        bool integer_literal = false;
        if (op.target == Target::kColor && scanner.SkipSpace()) {
          const std::string_view token = scanner.Token();
          integer_literal = !token.empty() && std::all_of(token.begin(), token.end(), [](char c) {
            return c >= '0' && c <= '9';
          });
        }
        if (!scanner.Next(&v)) {
          return ErrorAtLine(ctx_.name, scanner.line(),
                             absl::StrCat("point ", i, " of ", h_.points, ": ", scanner.error()));
        }
        switch (op.target) {
          case Target::kX:
            xyz[0] = QuantizeToType(op.type, v);
            break;
          case Target::kY:
            xyz[1] = QuantizeToType(op.type, v);
            break;
          case Target::kZ:
            xyz[2] = QuantizeToType(op.type, v);
            break;
          case Target::kNx:
            normal.x() = v;
            break;
          case Target::kNy:
            normal.y() = v;
            break;
          case Target::kNz:
            normal.z() = v;
            break;
          case Target::kColor: {
            std::uint32_t bits;
            if (op.letter == 'F' && !integer_literal) {
              const float f = static_cast<float>(v);
              std::memcpy(&bits, &f, 4);
            } else {
              bits = static_cast<std::uint32_t>(QuantizeToType(ScalarType::kUInt32, v));
            }
            color = ColorFromBits(bits);
            break;
          }
          case Target::kRadius:
            radius = v;
            break;
          case Target::kAttribute:
            builder_.attributes[op.attribute].push_back(QuantizeToType(op.type, v));
            break;
          case Target::kSkip:
            break;
        }
      }
      if (!FiniteXyz(xyz[0], xyz[1], xyz[2])) {
        ++ctx_.report->dropped_invalid;
        for (auto& column : builder_.attributes) column.pop_back();
        continue;
      }
      builder_.xyz.insert(builder_.xyz.end(), xyz, xyz + 3);
      if (builder_.has_normals) builder_.normals.push_back(normal);
      if (builder_.has_colors) builder_.colors.push_back(color);
      if (builder_.has_radii) builder_.radii.push_back(radius);
    }
    return absl::OkStatus();
  }

  const ReadContext& ctx_;
  const Header& h_;
  ReadProgress progress_;
  PointBuilder builder_;
  std::vector<Op> ops_;
  std::uint64_t record_ = 0;
  bool color_has_alpha_ = false;
  std::optional<PointSet> direct_;  // set by the binary paths
};

}  // namespace

absl::StatusOr<PointSet> ReadPcd(const ReadContext& ctx) {
  absl::StatusOr<Header> header = ParseHeader(ctx);
  if (!header.ok()) return header.status();
  PcdReader reader(ctx, *header);
  return reader.Run();
}

absl::StatusOr<std::string> WritePcd(const PointSet& set, bool binary,
                                     const Interrupter* interrupter) {
  const auto& meta = set.metadata();
  std::string color_field = "rgb";
  char color_letter = 'F';
  if (set.has_colors()) {
    auto it = meta.find("pcd.color_field");
    if (it != meta.end() && (it->second == "rgb" || it->second == "rgba")) {
      color_field = it->second;
      auto t = meta.find("pcd.color_type");
      color_letter = (t != meta.end() && t->second == "U") ? 'U' : 'F';
    } else {
      for (Slot s : LiveSlots(set)) {
        if (set.colors()[s].a != 255) {
          color_field = "rgba";
          color_letter = 'U';
          break;
        }
      }
    }
  }
  for (const AttributeSpec& spec : set.attributes()) {
    if (spec.name.empty() || spec.name.find_first_of(" \t\r\n") != std::string::npos) {
      return absl::InvalidArgumentError(
          absl::StrCat("attribute name '", spec.name, "' cannot be written to PCD"));
    }
  }
  // A 16-bit colour keeps its own fields (red green blue, U2) next to the packed 8-bit colour
  // every PCD reader understands: PCD has no 16-bit colour type.
  const WritePlan plan = PlanWrite(
      set, {"x", "y", "z", "normal_x", "normal_y", "normal_z", color_field, "radius", "_"},
      /*fold_case=*/false, /*wide_as_color=*/false);
  const std::vector<Slot>& slots = plan.slots;
  std::optional<ScalarType> source_type;
  if (auto it = meta.find("pcd.position_type"); it != meta.end()) {
    if (it->second == "F4") source_type = ScalarType::kFloat32;
    if (it->second == "F8") source_type = ScalarType::kFloat64;
  }
  const ScalarType position_type = PositionType(plan, source_type);
  struct OutField {
    std::string name;
    char letter;
    int size;
  };
  std::vector<OutField> fields;
  auto add = [&](std::string name, ScalarType type) {
    OutField f{std::move(name), 'F', 4};
    FromScalar(type, &f.letter, &f.size);
    fields.push_back(std::move(f));
  };
  add("x", position_type);
  add("y", position_type);
  add("z", position_type);
  if (set.has_normals()) {
    add("normal_x", ScalarType::kFloat32);
    add("normal_y", ScalarType::kFloat32);
    add("normal_z", ScalarType::kFloat32);
  }
  if (set.has_colors()) fields.push_back({color_field, color_letter, 4});
  if (set.has_radii()) add("radius", ScalarType::kFloat32);
  for (std::size_t i = 0; i < plan.attributes.size(); ++i) {
    add(plan.attribute_names[i], set.attributes()[plan.attributes[i]].type);
  }
  std::string out = "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS";
  for (const auto& f : fields) absl::StrAppend(&out, " ", f.name);
  out += "\nSIZE";
  for (const auto& f : fields) absl::StrAppend(&out, " ", f.size);
  out += "\nTYPE";
  for (const auto& f : fields) absl::StrAppend(&out, " ", std::string(1, f.letter));
  out += "\nCOUNT";
  for (std::size_t i = 0; i < fields.size(); ++i) out += " 1";
  std::string viewpoint = "0 0 0 1 0 0 0";
  if (auto it = meta.find("pcd.viewpoint"); it != meta.end() &&
                                            SplitWords(it->second).size() == 7 &&
                                            it->second.find('\n') == std::string::npos) {
    viewpoint = it->second;
  }
  absl::StrAppend(&out, "\nWIDTH ", slots.size(), "\nHEIGHT 1\nVIEWPOINT ", viewpoint, "\nPOINTS ",
                  slots.size(), "\nDATA ", binary ? "binary" : "ascii", "\n");

  auto color_bits = [&](Rgba c) {
    const std::uint8_t a = color_field == "rgba" ? c.a : 255;
    return (static_cast<std::uint32_t>(a) << 24) | (static_cast<std::uint32_t>(c.r) << 16) |
           (static_cast<std::uint32_t>(c.g) << 8) | c.b;
  };
  WriteProgress progress(interrupter, slots.size());
  if (binary) {
    std::size_t record = 0;
    for (const auto& f : fields) record += f.size;
    const std::size_t header_size = out.size();
    out.resize(header_size + record * slots.size());
    std::uint8_t* dst = reinterpret_cast<std::uint8_t*>(out.data()) + header_size;
    const int pos_size = ScalarTypeSize(position_type);
    for (std::size_t i = 0; i < slots.size(); ++i) {
      if (!progress.Update(i)) return absl::CancelledError("write cancelled");
      const Slot s = slots[i];
      const Eigen::Vector3d w = plan.World(s);
      for (int k = 0; k < 3; ++k) {
        StoreScalar(position_type, w[k], dst);
        dst += pos_size;
      }
      if (set.has_normals()) {
        std::memcpy(dst, set.normals()[s].data(), 12);
        dst += 12;
      }
      if (set.has_colors()) {
        const std::uint32_t bits = color_bits(set.colors()[s]);
        std::memcpy(dst, &bits, 4);
        dst += 4;
      }
      dst = StoreRadiusAndAttributes(plan, s, dst);
    }
  } else {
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
      if (set.has_colors()) {
        out += ' ';
        AppendInt(color_bits(set.colors()[s]), &out);
      }
      AppendRadiusAndAttributes(plan, s, &out);
      out += '\n';
    }
  }
  ReportProgress(interrupter, "write", 1.0);
  return out;
}

}  // namespace scanclean::io_internal
