#include "server/core/point_snapshot.h"

#include <algorithm>
#include <cstring>
#include <type_traits>

namespace scanclean {
namespace {

constexpr std::size_t kK = PointSnapshot::kChunkSlots;

std::size_t ChunksFor(std::size_t slots) { return (slots + kK - 1) / kK; }

template <typename T>
using Chunks = std::vector<std::shared_ptr<const std::vector<T>>>;

template <typename T>
std::shared_ptr<const std::vector<T>> CopyRange(std::span<const T> column, std::size_t begin,
                                                std::size_t end) {
  return std::make_shared<const std::vector<T>>(column.begin() + begin, column.begin() + end);
}

// The column types are plain values (integers, floats, Rgba, Eigen's fixed-size float vectors,
// which have no padding), so equal bits are equal values and the other way round.
template <typename T>
bool SameBits(const std::vector<T>& chunk, std::span<const T> column, std::size_t begin) {
  static_assert(std::is_standard_layout_v<T>);
  return std::memcmp(chunk.data(), column.data() + begin, chunk.size() * sizeof(T)) == 0;
}

// The chunks of `column` (slot_count `slots`): each untouched chunk of `old` of the right
// length is shared, each touched one is shared when its values did not change, copied
// otherwise. `whole` copies every chunk.
template <typename T>
void UpdateChunks(std::span<const T> column, std::size_t slots, const std::vector<char>& touched,
                  const Chunks<T>& old, bool whole, Chunks<T>* out) {
  const std::size_t n = ChunksFor(slots);
  out->resize(n);
  for (std::size_t c = 0; c < n; ++c) {
    const std::size_t begin = c * kK;
    const std::size_t end = std::min(begin + kK, slots);
    const bool reusable = !whole && c < old.size() && old[c]->size() == end - begin;
    if (reusable && (!touched[c] || SameBits(*old[c], column, begin))) {
      (*out)[c] = old[c];
    } else {
      (*out)[c] = CopyRange(column, begin, end);
    }
  }
}

template <typename T>
std::size_t ChunkBytes(const Chunks<T>& chunks) {
  std::size_t bytes = chunks.capacity() * sizeof(chunks[0]);
  for (const auto& c : chunks) bytes += c->capacity() * sizeof(T) + 2 * sizeof(void*);
  return bytes;
}

template <typename T>
std::span<const T> SpanOf(const Chunks<T>& chunks, std::size_t index) {
  if (index >= chunks.size()) return {};
  return *chunks[index];
}

}  // namespace

void PointSnapshot::CopyFrame(const PointSet& points) {
  origin_ = points.origin();
  has_normals_ = points.has_normals();
  has_colors_ = points.has_colors();
  has_radii_ = points.has_radii();
  attribute_specs_ = points.attributes();
  next_id_ = points.next_id();
  live_count_ = points.size();
  slot_count_ = points.slot_count();
}

std::shared_ptr<const PointSnapshot> PointSnapshot::Of(const PointSet& points) {
  std::shared_ptr<PointSnapshot> snap(new PointSnapshot());
  snap->CopyFrame(points);
  snap->metadata_ = std::make_shared<const std::map<std::string, std::string>>(points.metadata());
  const std::size_t slots = points.slot_count();
  const std::vector<char> none(ChunksFor(slots), 0);
  const bool whole = true;
  UpdateChunks(points.ids(), slots, none, {}, whole, &snap->ids_);
  UpdateChunks(points.positions(), slots, none, {}, whole, &snap->positions_);
  if (points.has_normals()) UpdateChunks(points.normals(), slots, none, {}, whole, &snap->normals_);
  if (points.has_colors()) UpdateChunks(points.colors(), slots, none, {}, whole, &snap->colors_);
  if (points.has_radii()) UpdateChunks(points.radii(), slots, none, {}, whole, &snap->radii_);
  snap->attributes_.resize(points.attributes().size());
  for (std::size_t a = 0; a < snap->attributes_.size(); ++a) {
    UpdateChunks(points.attribute(static_cast<int>(a)), slots, none, {}, whole,
                 &snap->attributes_[a]);
  }
  return snap;
}

std::shared_ptr<const PointSnapshot> PointSnapshot::Update(const PointSet& points,
                                                           std::span<const Slot> touched) const {
  std::shared_ptr<PointSnapshot> snap(new PointSnapshot());
  snap->CopyFrame(points);
  snap->metadata_ =
      *metadata_ == points.metadata()
          ? metadata_
          : std::make_shared<const std::map<std::string, std::string>>(points.metadata());
  const std::size_t slots = points.slot_count();
  std::vector<char> marks(ChunksFor(slots), 0);
  for (Slot s : touched) {
    if (s < slots) marks[s / kK] = 1;
  }
  UpdateChunks(points.ids(), slots, marks, ids_, false, &snap->ids_);
  UpdateChunks(points.positions(), slots, marks, positions_, false, &snap->positions_);
  if (points.has_normals()) {
    UpdateChunks(points.normals(), slots, marks, normals_, !has_normals_, &snap->normals_);
  }
  if (points.has_colors()) {
    UpdateChunks(points.colors(), slots, marks, colors_, !has_colors_, &snap->colors_);
  }
  if (points.has_radii()) {
    UpdateChunks(points.radii(), slots, marks, radii_, !has_radii_, &snap->radii_);
  }
  const bool same_attributes = points.attributes() == attribute_specs_;
  snap->attributes_.resize(points.attributes().size());
  for (std::size_t a = 0; a < snap->attributes_.size(); ++a) {
    UpdateChunks(points.attribute(static_cast<int>(a)), slots, marks,
                 same_attributes ? attributes_[a] : Chunks<double>{}, !same_attributes,
                 &snap->attributes_[a]);
  }
  return snap;
}

PointSnapshot::ChunkView PointSnapshot::chunk(std::size_t index) const {
  ChunkView view;
  view.owner_ = this;
  view.first_slot_ = static_cast<Slot>(index * kK);
  view.ids_ = SpanOf(ids_, index);
  view.positions_ = SpanOf(positions_, index);
  view.normals_ = SpanOf(normals_, index);
  view.colors_ = SpanOf(colors_, index);
  view.radii_ = SpanOf(radii_, index);
  view.attributes_.reserve(attributes_.size());
  for (const auto& column : attributes_) view.attributes_.push_back(SpanOf(column, index));
  return view;
}

void PointSnapshot::AppendSlots(std::span<const Slot> order, PointSet* out) const {
  std::vector<std::span<double>> attributes;
  for (std::size_t slot_index = 0; slot_index < order.size(); ++slot_index) {
    const Slot s = order[slot_index];
    const std::size_t c = s / kK;
    const std::size_t i = s % kK;
    const PointId id = (*ids_[c])[i];
    const Slot to = out->Restore(id, (*positions_[c])[i]);
    if (to == kNoSlot) continue;  // cannot happen: ids are unique
    if (has_normals_) out->mutable_normals()[to] = (*normals_[c])[i];
    if (has_colors_) out->mutable_colors()[to] = (*colors_[c])[i];
    if (has_radii_) out->mutable_radii()[to] = (*radii_[c])[i];
    for (std::size_t a = 0; a < attributes_.size(); ++a) {
      out->mutable_attribute(static_cast<int>(a))[to] = (*attributes_[a][c])[i];
    }
  }
}

namespace {

PointSet EmptyLike(const PointSnapshot& snap) {
  PointSet out(snap.origin());
  if (snap.has_normals()) out.EnableNormals();
  if (snap.has_colors()) out.EnableColors();
  if (snap.has_radii()) out.EnableRadii();
  for (const AttributeSpec& spec : snap.attributes()) out.AddAttribute(spec).IgnoreError();
  out.metadata() = snap.metadata();
  out.Reserve(snap.size());
  return out;
}

}  // namespace

PointSet PointSnapshot::ToPointSet() const {
  std::vector<Slot> order;
  order.reserve(live_count_);
  for (std::size_t c = 0; c < ids_.size(); ++c) {
    const std::vector<PointId>& ids = *ids_[c];
    for (std::size_t i = 0; i < ids.size(); ++i) {
      if (ids[i] != kInvalidPointId) order.push_back(static_cast<Slot>(c * kK + i));
    }
  }
  PointSet out = EmptyLike(*this);
  AppendSlots(order, &out);
  out.AdvanceNextId(next_id_);
  return out;
}

PointSet PointSnapshot::ToPointSetInIdOrder() const {
  std::vector<Slot> slot_of_id(next_id_, kNoSlot);
  for (std::size_t c = 0; c < ids_.size(); ++c) {
    const std::vector<PointId>& ids = *ids_[c];
    for (std::size_t i = 0; i < ids.size(); ++i) {
      if (ids[i] != kInvalidPointId && ids[i] < next_id_) {
        slot_of_id[ids[i]] = static_cast<Slot>(c * kK + i);
      }
    }
  }
  std::erase(slot_of_id, kNoSlot);
  PointSet out = EmptyLike(*this);
  AppendSlots(slot_of_id, &out);
  out.AdvanceNextId(next_id_);
  return out;
}

std::size_t PointSnapshot::MemoryBytes() const {
  std::size_t bytes = ChunkBytes(ids_) + ChunkBytes(positions_) + ChunkBytes(normals_) +
                      ChunkBytes(colors_) + ChunkBytes(radii_);
  for (const auto& column : attributes_) bytes += ChunkBytes(column);
  return bytes;
}

}  // namespace scanclean
