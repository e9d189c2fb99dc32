// Compact binary encoding of deltas and point columns for the store (little-endian, packed).
#ifndef SCANCLEAN_SERVER_SESSION_DELTA_CODEC_H_
#define SCANCLEAN_SERVER_SESSION_DELTA_CODEC_H_

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "absl/status/statusor.h"
#include "server/core/edit.h"

namespace scanclean {

// Layout: "SCD1", u64 version, u32 add_columns, u32 drop_columns, then the batches removed,
// changed_before, changed_after and added, each as
//   u32 n, u8 column flags (ids, normals, colours, radii), u32 attribute count,
//   ids (n x u32), positions (n x 3 x f32), normals (n x 3 x f32), colours (n x 4 x u8),
//   radii (n x f32), attributes (count x n x f64),
// with only the present columns written. All values little-endian.
std::string EncodeDelta(const Delta& delta);
// DataLoss when `bytes` is not a well-formed encoding.
absl::StatusOr<Delta> DecodeDelta(std::string_view bytes);

// Approximate heap bytes held by a delta (for the history and delta-log budgets).
std::size_t DeltaMemoryBytes(const Delta& delta);

// 64-bit checksum (XXH3) used for every blob in the store.
std::uint64_t Checksum(std::string_view bytes);

// Appends the raw little-endian bytes of a trivially copyable array to `out`.
void AppendBytes(const void* data, std::size_t size, std::string* out);

// Reads fixed-size values from a byte string, failing softly past its end.
class ByteReader {
 public:
  explicit ByteReader(std::string_view bytes) : bytes_(bytes) {}
  bool Read(void* out, std::size_t size) {
    if (bytes_.size() - pos_ < size) return false;
    std::copy_n(bytes_.data() + pos_, size, static_cast<char*>(out));
    pos_ += size;
    return true;
  }
  template <typename T>
  bool ReadValue(T* out) {
    return Read(out, sizeof(T));
  }
  bool ReadString(std::string* out);
  std::size_t remaining() const { return bytes_.size() - pos_; }

 private:
  std::string_view bytes_;
  std::size_t pos_ = 0;
};

template <typename T>
void AppendValue(const T& value, std::string* out) {
  AppendBytes(&value, sizeof(T), out);
}
void AppendString(std::string_view s, std::string* out);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_SESSION_DELTA_CODEC_H_
