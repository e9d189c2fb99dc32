#include "server/core/hash_grid.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <utility>

#include "absl/container/flat_hash_map.h"
#include "server/core/kd_index.h"

namespace scanclean {
namespace {

// Cell coordinates are packed as three 21-bit fields of a 64-bit key.
constexpr int kKeyBits = 21;
constexpr std::int64_t kCoordBias = std::int64_t{1} << (kKeyBits - 1);  // 2^20
constexpr std::int64_t kCoordMin = -kCoordBias;
constexpr std::int64_t kCoordMax = kCoordBias - 1;
constexpr std::uint32_t kNone = std::numeric_limits<std::uint32_t>::max();
constexpr float kInfinity = std::numeric_limits<float>::infinity();

using CellCoord = std::array<std::int64_t, 3>;

std::uint64_t PackKey(const CellCoord& c) {
  const std::uint64_t mask = (std::uint64_t{1} << kKeyBits) - 1;
  return (static_cast<std::uint64_t>(c[0] + kCoordBias) & mask) |
         ((static_cast<std::uint64_t>(c[1] + kCoordBias) & mask) << kKeyBits) |
         ((static_cast<std::uint64_t>(c[2] + kCoordBias) & mask) << (2 * kKeyBits));
}

CellCoord UnpackKey(std::uint64_t key) {
  const std::uint64_t mask = (std::uint64_t{1} << kKeyBits) - 1;
  return {static_cast<std::int64_t>(key & mask) - kCoordBias,
          static_cast<std::int64_t>((key >> kKeyBits) & mask) - kCoordBias,
          static_cast<std::int64_t>((key >> (2 * kKeyBits)) & mask) - kCoordBias};
}

// floor(v * inv_cell) clamped to the key range; NaN maps to the lowest cell.
std::int64_t CoordOf(float v, float inv_cell) {
  const double c = std::floor(static_cast<double>(v) * inv_cell);
  if (!(c >= static_cast<double>(kCoordMin))) return kCoordMin;
  if (c > static_cast<double>(kCoordMax)) return kCoordMax;
  return static_cast<std::int64_t>(c);
}

// Squared distance from `q` to the closed cell `c`.
float CellDist2(const Eigen::Vector3f& q, const CellCoord& c, float cell) {
  float d2 = 0.0f;
  for (int a = 0; a < 3; ++a) {
    const float lo = static_cast<float>(c[a]) * cell;
    const float hi = lo + cell;
    float d = 0.0f;
    if (q[a] < lo) d = lo - q[a];
    else if (q[a] > hi) d = q[a] - hi;
    // Outermost cells hold everything clamped into them.
    if ((c[a] == kCoordMin && q[a] < lo) || (c[a] == kCoordMax && q[a] > hi)) d = 0.0f;
    d2 += d * d;
  }
  return d2;
}

bool ByDistanceThenSlot(const Neighbor& a, const Neighbor& b) {
  return a.dist2 < b.dist2 || (a.dist2 == b.dist2 && a.slot < b.slot);
}

}  // namespace

struct HashGrid::Impl {
  // One record per cell; its slots live in pool[begin, begin + size), with room up to
  // begin + capacity.
  struct Cell {
    std::uint64_t key = 0;
    std::uint32_t begin = 0;
    std::uint32_t size = 0;
    std::uint32_t capacity = 0;
  };
  // Where a slot is: its cell (kNone = not indexed) and its index inside the cell.
  struct Entry {
    std::uint32_t cell = kNone;
    std::uint32_t index = 0;
  };

  float cell_size = 1.0f;
  float inv_cell = 1.0f;
  std::size_t size = 0;
  std::vector<Entry> entries;
  std::vector<Slot> pool;
  std::size_t pool_free = 0;  // pool entries not owned by any cell (holes left by relocation)
  std::vector<Cell> cells;
  std::vector<std::uint32_t> free_cells;
  absl::flat_hash_map<std::uint64_t, std::uint32_t> cell_of_key;

  CellCoord CoordsOf(const Eigen::Vector3f& p) const {
    return {CoordOf(p.x(), inv_cell), CoordOf(p.y(), inv_cell), CoordOf(p.z(), inv_cell)};
  }
  std::uint64_t KeyOf(const Eigen::Vector3f& p) const { return PackKey(CoordsOf(p)); }

  std::uint32_t FindCell(std::uint64_t key) const {
    auto it = cell_of_key.find(key);
    return it == cell_of_key.end() ? kNone : it->second;
  }

  std::uint32_t FindOrAddCell(std::uint64_t key) {
    auto [it, inserted] = cell_of_key.try_emplace(key, 0u);
    if (!inserted) return it->second;
    std::uint32_t id;
    if (!free_cells.empty()) {
      id = free_cells.back();
      free_cells.pop_back();
      cells[id] = Cell{key, 0, 0, 0};
    } else {
      id = static_cast<std::uint32_t>(cells.size());
      cells.push_back(Cell{key, 0, 0, 0});
    }
    it->second = id;
    return id;
  }

  // Grows a vector's capacity by 1/4 at a time (instead of doubling) to bound slack.
  template <typename T>
  static void GrowGently(std::vector<T>* v, std::size_t needed) {
    if (needed <= v->capacity()) return;
    v->reserve(std::max(needed, v->capacity() + v->capacity() / 4 + 16));
  }

  void EnsureEntry(Slot slot) {
    if (slot < entries.size()) return;
    GrowGently(&entries, static_cast<std::size_t>(slot) + 1);
    entries.resize(static_cast<std::size_t>(slot) + 1);
  }

  // Squeezes the holes out of the pool (cells keep their order; capacities become sizes).
  void Repack() {
    std::size_t total = 0;
    for (const Cell& c : cells) total += c.size;
    std::vector<Slot> packed;
    packed.reserve(total + total / 8 + 16);
    for (Cell& c : cells) {
      if (c.capacity == 0) continue;
      const std::uint32_t begin = static_cast<std::uint32_t>(packed.size());
      packed.insert(packed.end(), pool.begin() + c.begin, pool.begin() + c.begin + c.size);
      c.begin = begin;
      c.capacity = c.size;
    }
    pool.swap(packed);
    pool_free = 0;
  }

  // Moves cell `id` to a fresh range at the end of the pool with more room.
  void GrowCell(std::uint32_t id) {
    const std::uint32_t old_capacity = cells[id].capacity;
    const std::uint32_t new_capacity = std::max<std::uint32_t>(4, old_capacity + old_capacity / 4);
    // Before the pool has to grow, reclaim the holes if they are a quarter of it or more.
    if (pool.size() + new_capacity > pool.capacity() && 4 * pool_free >= pool.size()) Repack();
    GrowGently(&pool, pool.size() + new_capacity);
    Cell& c = cells[id];
    const std::uint32_t begin = static_cast<std::uint32_t>(pool.size());
    pool.resize(pool.size() + new_capacity, kNoSlot);
    std::copy(pool.begin() + c.begin, pool.begin() + c.begin + c.size, pool.begin() + begin);
    pool_free += c.capacity;
    c.begin = begin;
    c.capacity = new_capacity;
  }

  void Add(Slot slot, std::uint64_t key) {
    const std::uint32_t id = FindOrAddCell(key);
    if (cells[id].size == cells[id].capacity) GrowCell(id);
    Cell& c = cells[id];
    pool[c.begin + c.size] = slot;
    entries[slot] = Entry{id, c.size};
    ++c.size;
    ++size;
  }

  void Remove(Slot slot) {
    Entry& e = entries[slot];
    Cell& c = cells[e.cell];
    const Slot last = pool[c.begin + c.size - 1];
    pool[c.begin + e.index] = last;
    entries[last].index = e.index;
    --c.size;
    --size;
    if (c.size == 0) {
      cell_of_key.erase(c.key);
      pool_free += c.capacity;
      c.capacity = 0;
      free_cells.push_back(e.cell);
    }
    e = Entry{};
  }

  // Visits the cells overlapping the ball (q, radius) whose squared distance to q is at most
  // radius^2, calling fn(cell_id, cell_dist2). Enumerates either the coordinate range or all
  // cells, whichever is fewer.
  template <typename Fn>
  void ForEachCellNear(const Eigen::Vector3f& q, float radius, Fn&& fn) const {
    if (cell_of_key.empty() || !(radius >= 0.0f) || !q.allFinite()) return;
    // A hair of slack so that float rounding in the distance test never loses a point.
    const float reach = radius * (1.0f + 1e-5f) + 1e-30f;
    const float r2 = radius * radius;
    CellCoord lo, hi;
    double count = 1.0;
    for (int a = 0; a < 3; ++a) {
      lo[a] = CoordOf(q[a] - reach, inv_cell);
      hi[a] = CoordOf(q[a] + reach, inv_cell);
      count *= static_cast<double>(hi[a] - lo[a] + 1);
    }
    if (count > static_cast<double>(cell_of_key.size())) {
      for (const auto& [key, id] : cell_of_key) {
        const float d2 = CellDist2(q, UnpackKey(key), cell_size);
        if (d2 <= r2 * (1.0f + 1e-4f)) fn(id, d2);
      }
      return;
    }
    CellCoord c;
    for (c[2] = lo[2]; c[2] <= hi[2]; ++c[2]) {
      for (c[1] = lo[1]; c[1] <= hi[1]; ++c[1]) {
        for (c[0] = lo[0]; c[0] <= hi[0]; ++c[0]) {
          const float d2 = CellDist2(q, c, cell_size);
          if (d2 > r2 * (1.0f + 1e-4f)) continue;
          const std::uint32_t id = FindCell(PackKey(c));
          if (id != kNone) fn(id, d2);
        }
      }
    }
  }
};

HashGrid::HashGrid(float cell_size) : impl_(std::make_unique<Impl>()) {
  if (!(cell_size > 0.0f) || !std::isfinite(cell_size)) cell_size = 1.0f;
  impl_->cell_size = cell_size;
  impl_->inv_cell = 1.0f / cell_size;
}
HashGrid::~HashGrid() = default;
HashGrid::HashGrid(HashGrid&&) noexcept = default;
HashGrid& HashGrid::operator=(HashGrid&&) noexcept = default;

float HashGrid::cell_size() const { return impl_->cell_size; }
std::size_t HashGrid::size() const { return impl_->size; }
std::size_t HashGrid::cell_count() const { return impl_->cell_of_key.size(); }

void HashGrid::Clear() {
  const float cell = impl_->cell_size;
  impl_ = std::make_unique<Impl>();
  impl_->cell_size = cell;
  impl_->inv_cell = 1.0f / cell;
}

void HashGrid::Build(const PointSet& set) {
  Clear();
  Impl& g = *impl_;
  const auto positions = set.positions();
  const std::size_t slots = set.slot_count();
  g.entries.assign(slots, Impl::Entry{});
  // Pass 1: cell of every live slot, and cell sizes.
  for (Slot s = 0; s < slots; ++s) {
    if (!set.is_live(s)) continue;
    const std::uint32_t id = g.FindOrAddCell(g.KeyOf(positions[s]));
    g.entries[s].cell = id;
    ++g.cells[id].capacity;  // counts for now
  }
  // Pass 2: exact ranges in the pool, in order of first appearance.
  std::uint32_t begin = 0;
  for (Impl::Cell& c : g.cells) {
    c.begin = begin;
    begin += c.capacity;
  }
  g.cells.shrink_to_fit();
  g.pool.assign(begin, kNoSlot);
  for (Slot s = 0; s < slots; ++s) {
    Impl::Entry& e = g.entries[s];
    if (e.cell == kNone) continue;
    Impl::Cell& c = g.cells[e.cell];
    e.index = c.size++;
    g.pool[c.begin + e.index] = s;
  }
  g.size = set.size();
}

void HashGrid::Insert(Slot slot, const Eigen::Vector3f& position) {
  if (slot == kNoSlot) return;
  if (Indexed(slot)) {
    Move(slot, position);
    return;
  }
  impl_->EnsureEntry(slot);
  impl_->Add(slot, impl_->KeyOf(position));
}

void HashGrid::Erase(Slot slot) {
  if (!Indexed(slot)) return;
  impl_->Remove(slot);
}

void HashGrid::Move(Slot slot, const Eigen::Vector3f& new_position) {
  if (!Indexed(slot)) {
    Insert(slot, new_position);
    return;
  }
  const std::uint64_t key = impl_->KeyOf(new_position);
  if (impl_->cells[impl_->entries[slot].cell].key == key) return;
  impl_->Remove(slot);
  impl_->Add(slot, key);
}

bool HashGrid::Indexed(Slot slot) const {
  return slot < impl_->entries.size() && impl_->entries[slot].cell != kNone;
}

void HashGrid::RadiusSearch(const PointSet& set, const Eigen::Vector3f& query, float radius,
                            std::vector<Neighbor>* out) const {
  out->clear();
  const Impl& g = *impl_;
  const auto positions = set.positions();
  const float r2 = radius * radius;
  g.ForEachCellNear(query, radius, [&](std::uint32_t id, float) {
    const Impl::Cell& c = g.cells[id];
    for (std::uint32_t i = c.begin, end = c.begin + c.size; i < end; ++i) {
      const Slot s = g.pool[i];
      const float d2 = (positions[s] - query).squaredNorm();
      if (d2 <= r2 && d2 < kInfinity) out->push_back(Neighbor{s, d2});
    }
  });
}

void HashGrid::KnnSearch(const PointSet& set, const Eigen::Vector3f& query, int k,
                         float max_radius, std::vector<Neighbor>* out) const {
  out->clear();
  if (k <= 0) return;
  const Impl& g = *impl_;
  const auto positions = set.positions();
  const float r2 = max_radius * max_radius;
  // Candidate cells, nearest first, so that the search can stop early.
  struct NearCell {
    float dist2;
    std::uint32_t id;
  };
  std::vector<NearCell> near;
  near.reserve(27);
  g.ForEachCellNear(query, max_radius,
                    [&](std::uint32_t id, float d2) { near.push_back(NearCell{d2, id}); });
  std::sort(near.begin(), near.end(), [](const NearCell& a, const NearCell& b) {
    return a.dist2 < b.dist2 || (a.dist2 == b.dist2 && a.id < b.id);
  });
  const std::size_t cap = static_cast<std::size_t>(k);
  // `out` is a max-heap on (dist2, slot) of the best candidates so far.
  for (const NearCell& nc : near) {
    if (out->size() == cap && nc.dist2 > out->front().dist2) break;
    const Impl::Cell& c = g.cells[nc.id];
    for (std::uint32_t i = c.begin, end = c.begin + c.size; i < end; ++i) {
      const Slot s = g.pool[i];
      const float d2 = (positions[s] - query).squaredNorm();
      if (!(d2 <= r2) || d2 == kInfinity) continue;
      const Neighbor n{s, d2};
      if (out->size() < cap) {
        out->push_back(n);
        std::push_heap(out->begin(), out->end(), ByDistanceThenSlot);
      } else if (ByDistanceThenSlot(n, out->front())) {
        std::pop_heap(out->begin(), out->end(), ByDistanceThenSlot);
        out->back() = n;
        std::push_heap(out->begin(), out->end(), ByDistanceThenSlot);
      }
    }
  }
  std::sort_heap(out->begin(), out->end(), ByDistanceThenSlot);
}

std::size_t HashGrid::MemoryBytes() const {
  const Impl& g = *impl_;
  using MapValue = std::pair<const std::uint64_t, std::uint32_t>;
  return sizeof(HashGrid) + sizeof(Impl) + g.entries.capacity() * sizeof(Impl::Entry) +
         g.pool.capacity() * sizeof(Slot) + g.cells.capacity() * sizeof(Impl::Cell) +
         g.free_cells.capacity() * sizeof(std::uint32_t) +
         g.cell_of_key.capacity() * (sizeof(MapValue) + 1);
}

void HashGrid::ShrinkToFit() {
  Impl& g = *impl_;
  g.Repack();
  g.pool.shrink_to_fit();
  g.entries.shrink_to_fit();
  g.free_cells.shrink_to_fit();
  g.cells.shrink_to_fit();
}

void HashGrid::CellsInBox(const Eigen::AlignedBox3f& box, std::vector<std::uint32_t>* cells) const {
  cells->clear();
  const Impl& g = *impl_;
  if (g.cell_of_key.empty() || box.isEmpty()) return;
  if (box.min().hasNaN() || box.max().hasNaN()) return;
  CellCoord lo, hi;
  double count = 1.0;
  for (int a = 0; a < 3; ++a) {
    lo[a] = CoordOf(box.min()[a], g.inv_cell);
    hi[a] = CoordOf(box.max()[a], g.inv_cell);
    count *= static_cast<double>(hi[a] - lo[a] + 1);
  }
  if (count > static_cast<double>(g.cell_of_key.size())) {
    for (std::uint32_t id = 0; id < g.cells.size(); ++id) {
      if (g.cells[id].size > 0) cells->push_back(id);
    }
    return;
  }
  CellCoord c;
  for (c[2] = lo[2]; c[2] <= hi[2]; ++c[2]) {
    for (c[1] = lo[1]; c[1] <= hi[1]; ++c[1]) {
      for (c[0] = lo[0]; c[0] <= hi[0]; ++c[0]) {
        const std::uint32_t id = g.FindCell(PackKey(c));
        if (id != kNone) cells->push_back(id);
      }
    }
  }
}

std::span<const Slot> HashGrid::CellSlots(std::uint32_t cell) const {
  const Impl::Cell& c = impl_->cells[cell];
  return std::span<const Slot>(impl_->pool.data() + c.begin, c.size);
}

float EstimateCellSize(const PointSet& set, int samples) {
  constexpr float kFallback = 1.0f;
  if (set.size() < 2) return kFallback;
  KdIndex index;
  if (!index.Build(set).ok() || index.size() < 2) return kFallback;
  const std::span<const Slot> slots = index.SlotsInTreeOrder();
  const auto positions = set.positions();
  Eigen::AlignedBox3f bounds;
  for (Slot s : slots) bounds.extend(positions[s]);
  const float extent = bounds.sizes().maxCoeff();
  if (!(extent > 0.0f)) return kFallback;

  // Evenly strided samples (tree order spreads them over the whole set).
  const std::size_t n = slots.size();
  const std::size_t wanted = static_cast<std::size_t>(std::max(1, samples));
  const std::size_t stride = std::max<std::size_t>(1, n / wanted);
  std::vector<float> spacing;
  std::vector<Neighbor> nn;
  for (std::size_t i = 0; i < n && spacing.size() < wanted; i += stride) {
    const Eigen::Vector3f& p = positions[slots[i]];
    // Nearest neighbour at a positive distance; widen the query past runs of duplicates.
    for (int k = 8; k <= 512; k *= 4) {
      index.Knn(p, k, &nn);
      auto it = std::find_if(nn.begin(), nn.end(), [](const Neighbor& m) { return m.dist2 > 0.0f; });
      if (it != nn.end()) {
        spacing.push_back(std::sqrt(it->dist2));
        break;
      }
      if (nn.size() < static_cast<std::size_t>(k)) break;  // whole set seen
    }
  }
  if (spacing.empty()) return kFallback;
  auto mid = spacing.begin() + spacing.size() / 2;
  std::nth_element(spacing.begin(), mid, spacing.end());
  const float cell = kCellSizeFactor * *mid;
  const float min_cell = extent / static_cast<float>(std::int64_t{1} << kKeyBits);
  if (!std::isfinite(cell) || !(cell > 0.0f)) return kFallback;
  return std::max(cell, min_cell);
}

}  // namespace scanclean
