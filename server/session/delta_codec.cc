#include "server/session/delta_codec.h"

#include <xxhash.h>

#include <algorithm>
#include <bit>
#include <cstring>

#include "absl/strings/str_cat.h"

namespace scanclean {

// The encoding is defined as little-endian; this build copies memory as is.
static_assert(std::endian::native == std::endian::little,
              "the store encoding assumes a little-endian host");
static_assert(sizeof(Eigen::Vector3f) == 12 && sizeof(Rgba) == 4);

namespace {

constexpr char kMagic[4] = {'S', 'C', 'D', '1'};
enum BatchFlags : std::uint8_t {
  kHasIds = 1u << 0,
  kHasNormals = 1u << 1,
  kHasColors = 1u << 2,
  kHasRadii = 1u << 3,
};

template <typename T>
void AppendVector(const std::vector<T>& v, std::string* out) {
  AppendBytes(v.data(), v.size() * sizeof(T), out);
}

void EncodeBatch(const PointBatch& batch, std::string* out) {
  const auto n = static_cast<std::uint32_t>(batch.size());
  std::uint8_t flags = 0;
  if (!batch.ids.empty()) flags |= kHasIds;
  if (!batch.normals.empty()) flags |= kHasNormals;
  if (!batch.colors.empty()) flags |= kHasColors;
  if (!batch.radii.empty()) flags |= kHasRadii;
  AppendValue(n, out);
  AppendValue(flags, out);
  AppendValue(static_cast<std::uint32_t>(batch.attributes.size()), out);
  if (flags & kHasIds) AppendVector(batch.ids, out);
  AppendVector(batch.positions, out);
  if (flags & kHasNormals) AppendVector(batch.normals, out);
  if (flags & kHasColors) AppendVector(batch.colors, out);
  if (flags & kHasRadii) AppendVector(batch.radii, out);
  for (const auto& column : batch.attributes) AppendVector(column, out);
}

template <typename T>
bool ReadVector(ByteReader& reader, std::size_t n, std::vector<T>* v) {
  if (reader.remaining() / sizeof(T) < n) return false;
  v->resize(n);
  return reader.Read(v->data(), n * sizeof(T));
}

bool DecodeBatch(ByteReader& reader, PointBatch* batch) {
  std::uint32_t n = 0;
  std::uint8_t flags = 0;
  std::uint32_t attributes = 0;
  if (!reader.ReadValue(&n) || !reader.ReadValue(&flags) || !reader.ReadValue(&attributes)) {
    return false;
  }
  // Every point takes at least 12 bytes; reject counts the remaining bytes cannot hold.
  if (n > reader.remaining() / 12 || attributes > 4096) return false;
  if ((flags & kHasIds) && !ReadVector(reader, n, &batch->ids)) return false;
  if (!ReadVector(reader, n, &batch->positions)) return false;
  if ((flags & kHasNormals) && !ReadVector(reader, n, &batch->normals)) return false;
  if ((flags & kHasColors) && !ReadVector(reader, n, &batch->colors)) return false;
  if ((flags & kHasRadii) && !ReadVector(reader, n, &batch->radii)) return false;
  batch->attributes.resize(attributes);
  for (auto& column : batch->attributes) {
    if (!ReadVector(reader, n, &column)) return false;
  }
  return true;
}

std::size_t BatchBytes(const PointBatch& b) {
  std::size_t bytes = b.ids.capacity() * sizeof(PointId) +
                      b.positions.capacity() * sizeof(Eigen::Vector3f) +
                      b.normals.capacity() * sizeof(Eigen::Vector3f) +
                      b.colors.capacity() * sizeof(Rgba) + b.radii.capacity() * sizeof(float);
  for (const auto& column : b.attributes) bytes += column.capacity() * sizeof(double);
  return bytes;
}

}  // namespace

void AppendBytes(const void* data, std::size_t size, std::string* out) {
  if (size == 0) return;
  out->append(static_cast<const char*>(data), size);
}

void AppendString(std::string_view s, std::string* out) {
  AppendValue(static_cast<std::uint32_t>(s.size()), out);
  out->append(s.data(), s.size());
}

bool ByteReader::ReadString(std::string* out) {
  std::uint32_t size = 0;
  if (!ReadValue(&size) || remaining() < size) return false;
  out->resize(size);
  return Read(out->data(), size);
}

std::string EncodeDelta(const Delta& delta) {
  std::string out;
  out.reserve(64 + DeltaMemoryBytes(delta));
  out.append(kMagic, sizeof(kMagic));
  AppendValue(static_cast<std::uint64_t>(delta.version), &out);
  AppendValue(static_cast<std::uint32_t>(delta.add_columns), &out);
  AppendValue(static_cast<std::uint32_t>(delta.drop_columns), &out);
  EncodeBatch(delta.removed, &out);
  EncodeBatch(delta.changed_before, &out);
  EncodeBatch(delta.changed_after, &out);
  EncodeBatch(delta.added, &out);
  return out;
}

absl::StatusOr<Delta> DecodeDelta(std::string_view bytes) {
  ByteReader reader(bytes);
  char magic[4];
  Delta delta;
  std::uint64_t version = 0;
  std::uint32_t add = 0;
  std::uint32_t drop = 0;
  if (!reader.Read(magic, 4) || std::memcmp(magic, kMagic, 4) != 0 || !reader.ReadValue(&version) ||
      !reader.ReadValue(&add) || !reader.ReadValue(&drop) || !DecodeBatch(reader, &delta.removed) ||
      !DecodeBatch(reader, &delta.changed_before) || !DecodeBatch(reader, &delta.changed_after) ||
      !DecodeBatch(reader, &delta.added) || reader.remaining() != 0) {
    return absl::DataLossError(absl::StrCat("malformed journal entry (", bytes.size(), " bytes)"));
  }
  delta.version = version;
  delta.add_columns = add;
  delta.drop_columns = drop;
  return delta;
}

std::size_t DeltaMemoryBytes(const Delta& delta) {
  return sizeof(Delta) + BatchBytes(delta.removed) + BatchBytes(delta.changed_before) +
         BatchBytes(delta.changed_after) + BatchBytes(delta.added);
}

std::uint64_t Checksum(std::string_view bytes) { return XXH3_64bits(bytes.data(), bytes.size()); }

}  // namespace scanclean
