#include "server/core/hash_grid.h"

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <limits>
#include <memory>
#include <span>
#include <utility>
#include <vector>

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

// Coarse cells group kCoarseSide^3 fine cells (fine coordinate >> kCoarseShift); their keys
// pack the coarse coordinates like fine keys. kCoordMin and kCoordMax + 1 are multiples of
// kCoarseSide, so the outermost fine cells lie in the outermost coarse cells.
constexpr int kCoarseShift = 3;
constexpr std::int64_t kCoarseSide = std::int64_t{1} << kCoarseShift;
// Ranges of more fine cells than kCoarseMinCells, and at least kCoarseMinCellsPerBlock fine
// cells per coarse cell they overlap, are enumerated through the coarse cells. In the
// worst case (every coarse cell full) that costs one lookup per coarse cell on top of the
// probes of the fine path, at most 1/8 more; usually far fewer. Narrower ranges (27 cells for
// a radius of one cell) and thin slivers keep one hash probe per fine cell.
constexpr double kCoarseMinCells = 128.0;
constexpr double kCoarseMinCellsPerBlock = 8.0;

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

// floor(v * inv_cell) clamped to the key range; NaN maps to the lowest cell. (Truncation
// plus a correction instead of std::floor, which is a library call without SSE4.1.)
std::int64_t CoordOf(float v, float inv_cell) {
  const double x = static_cast<double>(v) * inv_cell;
  if (!(x >= static_cast<double>(kCoordMin))) return kCoordMin;
  if (x >= static_cast<double>(kCoordMax) + 1.0) return kCoordMax;
  const std::int64_t t = static_cast<std::int64_t>(x);
  return t - static_cast<std::int64_t>(static_cast<double>(t) > x);
}

CellCoord CoarseOf(const CellCoord& c) {
  return {c[0] >> kCoarseShift, c[1] >> kCoarseShift, c[2] >> kCoarseShift};
}

// Squared distance from `q` to the closed block of cells `lo`..`hi` (inclusive; lo == hi is
// one cell). A block's bounds are computed as those of its corner cells, and float rounding is
// monotone, so a block's distance never exceeds that of any cell inside it.
float BlockDist2(const Eigen::Vector3f& q, const CellCoord& lo, const CellCoord& hi, float cell) {
  float d2 = 0.0f;
  for (int a = 0; a < 3; ++a) {
    const float low = static_cast<float>(lo[a]) * cell;
    const float high = static_cast<float>(hi[a]) * cell + cell;
    float d = 0.0f;
    if (q[a] < low)
      d = low - q[a];
    else if (q[a] > high)
      d = q[a] - high;
    // Outermost cells hold everything clamped into them.
    if ((lo[a] == kCoordMin && q[a] < low) || (hi[a] == kCoordMax && q[a] > high)) d = 0.0f;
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
  // begin + capacity. `coarse_index` is the cell's index in the list of its coarse cell.
  struct Cell {
    std::uint64_t key = 0;
    std::uint32_t begin = 0;
    std::uint32_t size = 0;
    std::uint32_t capacity = 0;
    std::uint32_t coarse_index = 0;
  };
  static_assert(sizeof(Cell) == 24, "the coarse index fills what was padding");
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
  // The ids of the existing cells inside each coarse cell that holds any (unordered), so that
  // a wide query visits the occupied cells of its range without probing every coordinate.
  absl::flat_hash_map<std::uint64_t, std::vector<std::uint32_t>> cells_of_coarse;
  std::size_t coarse_list_capacity = 0;  // sum of the lists' capacities, for MemoryBytes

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

  static std::uint64_t CoarseKeyOf(std::uint64_t key) { return PackKey(CoarseOf(UnpackKey(key))); }

  // Appends the new cell `id` to the list of its coarse cell. (Build fills the lists itself.)
  void AddToCoarse(std::uint32_t id) {
    std::vector<std::uint32_t>& list = cells_of_coarse[CoarseKeyOf(cells[id].key)];
    const std::size_t old_capacity = list.capacity();
    cells[id].coarse_index = static_cast<std::uint32_t>(list.size());
    list.push_back(id);
    coarse_list_capacity += list.capacity() - old_capacity;
  }

  // Swap-removes the cell `id` (about to be freed) from the list of its coarse cell, and drops
  // the coarse cell when that was its last cell.
  void RemoveFromCoarse(std::uint32_t id) {
    const auto it = cells_of_coarse.find(CoarseKeyOf(cells[id].key));
    std::vector<std::uint32_t>& list = it->second;
    const std::uint32_t index = cells[id].coarse_index;
    list[index] = list.back();
    cells[list[index]].coarse_index = index;
    list.pop_back();
    if (list.empty()) {
      coarse_list_capacity -= list.capacity();
      cells_of_coarse.erase(it);
    }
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
    if (cells[id].size == 0) AddToCoarse(id);  // a new cell (empty cells are erased)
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
      RemoveFromCoarse(e.cell);
      pool_free += c.capacity;
      c.capacity = 0;
      free_cells.push_back(e.cell);
    }
    e = Entry{};
  }

  // Calls fn(cell_id, d2) for every existing cell with coordinates in `lo`..`hi` (inclusive,
  // within the key range) whose d2 = block_dist2(c, c) is at most `limit`, in no particular
  // order. block_dist2(blo, bhi) must bound from below the value of every cell of the block
  // blo..bhi; blocks above `limit` are skipped whole.
  //
  // Narrow ranges probe the hash map once per coordinate (or scan every cell when the grid
  // has fewer). Wide ranges go through the coarse cells: each existing coarse cell the range
  // overlaps either scans its list of cells or probes the coordinates of its overlap with the
  // range, whichever is fewer, so the cost is about the coarse cells of the range plus the
  // occupied cells near it, however empty the range is.
  template <typename BlockDist2Fn, typename Fn>
  void ForEachCellInRange(const CellCoord& lo, const CellCoord& hi, float limit,
                          BlockDist2Fn&& block_dist2, Fn&& fn) const {
    double count = 1.0;
    for (int a = 0; a < 3; ++a) count *= static_cast<double>(hi[a] - lo[a] + 1);
    auto probe = [&](const CellCoord& from, const CellCoord& to) {
      CellCoord c;
      for (c[2] = from[2]; c[2] <= to[2]; ++c[2]) {
        for (c[1] = from[1]; c[1] <= to[1]; ++c[1]) {
          for (c[0] = from[0]; c[0] <= to[0]; ++c[0]) {
            const float d2 = block_dist2(c, c);
            if (d2 > limit) continue;
            const std::uint32_t id = FindCell(PackKey(c));
            if (id != kNone) fn(id, d2);
          }
        }
      }
    };
    auto scan = [&](std::span<const std::uint32_t> ids, const CellCoord& from,
                    const CellCoord& to) {
      for (std::uint32_t id : ids) {
        const CellCoord c = UnpackKey(cells[id].key);
        if (c[0] < from[0] || c[0] > to[0] || c[1] < from[1] || c[1] > to[1] || c[2] < from[2] ||
            c[2] > to[2]) {
          continue;
        }
        const float d2 = block_dist2(c, c);
        if (d2 <= limit) fn(id, d2);
      }
    };
    const CellCoord coarse_lo = CoarseOf(lo), coarse_hi = CoarseOf(hi);
    double coarse_count = 1.0;
    for (int a = 0; a < 3; ++a) {
      coarse_count *= static_cast<double>(coarse_hi[a] - coarse_lo[a] + 1);
    }
    if (count <= kCoarseMinCells || count < kCoarseMinCellsPerBlock * coarse_count) {
      if (count <= static_cast<double>(cell_of_key.size())) {
        probe(lo, hi);
        return;
      }
      for (const auto& [key, id] : cell_of_key) scan(std::span(&id, 1), lo, hi);
      return;
    }
    // One coarse cell: the part of the range inside it, then its cells.
    auto visit = [&](const CellCoord& coarse, const std::vector<std::uint32_t>& ids) {
      CellCoord from, to;
      double overlap = 1.0;
      for (int a = 0; a < 3; ++a) {
        from[a] = std::max(lo[a], coarse[a] << kCoarseShift);
        to[a] = std::min(hi[a], (coarse[a] << kCoarseShift) + (kCoarseSide - 1));
        overlap *= static_cast<double>(to[a] - from[a] + 1);
      }
      if (block_dist2(from, to) > limit) return;
      if (static_cast<double>(ids.size()) <= overlap) {
        scan(ids, from, to);
      } else {
        probe(from, to);
      }
    };
    if (coarse_count > static_cast<double>(cells_of_coarse.size())) {
      for (const auto& [key, ids] : cells_of_coarse) {
        const CellCoord coarse = UnpackKey(key);
        bool inside = true;
        for (int a = 0; a < 3; ++a) {
          inside = inside && coarse[a] >= coarse_lo[a] && coarse[a] <= coarse_hi[a];
        }
        if (inside) visit(coarse, ids);
      }
      return;
    }
    CellCoord coarse;
    for (coarse[2] = coarse_lo[2]; coarse[2] <= coarse_hi[2]; ++coarse[2]) {
      for (coarse[1] = coarse_lo[1]; coarse[1] <= coarse_hi[1]; ++coarse[1]) {
        for (coarse[0] = coarse_lo[0]; coarse[0] <= coarse_hi[0]; ++coarse[0]) {
          const auto it = cells_of_coarse.find(PackKey(coarse));
          if (it != cells_of_coarse.end()) visit(coarse, it->second);
        }
      }
    }
  }

  // Visits the cells overlapping the ball (q, radius) whose squared distance to q is at most
  // radius^2, calling fn(cell_id, cell_dist2).
  template <typename Fn>
  void ForEachCellNear(const Eigen::Vector3f& q, float radius, Fn&& fn) const {
    if (cell_of_key.empty() || !(radius >= 0.0f) || !q.allFinite()) return;
    // A hair of slack so that float rounding in the distance test never loses a point.
    const float reach = radius * (1.0f + 1e-5f) + 1e-30f;
    const float r2 = radius * radius;
    CellCoord lo, hi;
    for (int a = 0; a < 3; ++a) {
      lo[a] = CoordOf(q[a] - reach, inv_cell);
      hi[a] = CoordOf(q[a] + reach, inv_cell);
    }
    ForEachCellInRange(
        lo, hi, r2 * (1.0f + 1e-4f),
        [&](const CellCoord& from, const CellCoord& to) {
          return BlockDist2(q, from, to, cell_size);
        },
        fn);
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
  // Pass 3: the coarse lists. Cells are numbered in order of first appearance, so in a
  // spatially ordered set consecutive cells mostly share a coarse cell: one lookup per run.
  std::uint64_t run_key = 0;
  std::vector<std::uint32_t>* run = nullptr;
  for (std::uint32_t id = 0; id < g.cells.size(); ++id) {
    const std::uint64_t coarse_key = Impl::CoarseKeyOf(g.cells[id].key);
    if (run == nullptr || coarse_key != run_key) {
      run = &g.cells_of_coarse[coarse_key];
      run_key = coarse_key;
    }
    g.cells[id].coarse_index = static_cast<std::uint32_t>(run->size());
    run->push_back(id);
  }
  for (auto& [key, ids] : g.cells_of_coarse) {
    ids.shrink_to_fit();  // no doubling slack after a build (a few thousand small copies)
    g.coarse_list_capacity += ids.capacity();
  }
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
      const float d2 = SquaredDistance(query, positions[s]);
      if (d2 <= r2 && d2 < kInfinity) out->push_back(Neighbor{s, d2});
    }
  });
}

void HashGrid::KnnSearch(const PointSet& set, const Eigen::Vector3f& query, int k, float max_radius,
                         std::vector<Neighbor>* out) const {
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
  g.ForEachCellNear(query, max_radius, [&](std::uint32_t id, float d2) {
    near.push_back(NearCell{d2, id});
  });
  std::sort(near.begin(), near.end(), [](const NearCell& a, const NearCell& b) {
    return a.dist2 < b.dist2 || (a.dist2 == b.dist2 && a.id < b.id);
  });
  const std::size_t cap = static_cast<std::size_t>(k);
  // `out` is a max-heap on (dist2, slot) of the best candidates so far.
  for (const NearCell& nc : near) {
    // A cell's distance is computed from rounded boundaries: only one clearly beyond the k-th
    // distance ends the search, so that a point tied with it is never missed.
    if (out->size() == cap && nc.dist2 > out->front().dist2 * (1.0f + 1e-4f)) break;
    const Impl::Cell& c = g.cells[nc.id];
    for (std::uint32_t i = c.begin, end = c.begin + c.size; i < end; ++i) {
      const Slot s = g.pool[i];
      const float d2 = SquaredDistance(query, positions[s]);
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
  using CoarseValue = std::pair<const std::uint64_t, std::vector<std::uint32_t>>;
  return sizeof(HashGrid) + sizeof(Impl) + g.entries.capacity() * sizeof(Impl::Entry) +
         g.pool.capacity() * sizeof(Slot) + g.cells.capacity() * sizeof(Impl::Cell) +
         g.free_cells.capacity() * sizeof(std::uint32_t) +
         g.cell_of_key.capacity() * (sizeof(MapValue) + 1) +
         g.cells_of_coarse.capacity() * (sizeof(CoarseValue) + 1) +
         g.coarse_list_capacity * sizeof(std::uint32_t);
}

void HashGrid::ShrinkToFit() {
  Impl& g = *impl_;
  g.Repack();
  g.pool.shrink_to_fit();
  g.entries.shrink_to_fit();
  g.free_cells.shrink_to_fit();
  g.cells.shrink_to_fit();
  g.coarse_list_capacity = 0;
  for (auto& [key, ids] : g.cells_of_coarse) {
    ids.shrink_to_fit();
    g.coarse_list_capacity += ids.capacity();
  }
}

void HashGrid::CellsInBox(const Eigen::AlignedBox3f& box, std::vector<std::uint32_t>* cells) const {
  cells->clear();
  const Impl& g = *impl_;
  if (g.cell_of_key.empty() || box.isEmpty()) return;
  if (box.min().hasNaN() || box.max().hasNaN()) return;
  CellCoord lo, hi;
  for (int a = 0; a < 3; ++a) {
    lo[a] = CoordOf(box.min()[a], g.inv_cell);
    hi[a] = CoordOf(box.max()[a], g.inv_cell);
  }
  g.ForEachCellInRange(
      lo, hi, 0.0f, [](const CellCoord&, const CellCoord&) { return 0.0f; },
      [&](std::uint32_t id, float) { cells->push_back(id); });
}

std::span<const Slot> HashGrid::CellSlots(std::uint32_t cell) const {
  const Impl::Cell& c = impl_->cells[cell];
  return std::span<const Slot>(impl_->pool.data() + c.begin, c.size);
}

namespace {

// --- SpatialSlotOrder ----------------------------------------------------------------------

// Spreads the low 21 bits of `v` to every third bit.
std::uint64_t SpreadBits(std::uint64_t v) {
  v &= 0x1fffff;
  v = (v | (v << 32)) & 0x1f00000000ffffull;
  v = (v | (v << 16)) & 0x1f0000ff0000ffull;
  v = (v | (v << 8)) & 0x100f00f00f00f00full;
  v = (v | (v << 4)) & 0x10c30c30c30c30c3ull;
  v = (v | (v << 2)) & 0x1249249249249249ull;
  return v;
}

// Stable LSD radix sort of `items` by the bits [first_bit, first_bit + bits) of key(item)
// (8-bit digits; digits equal for every item are skipped). The scratch buffer is left
// uninitialised: zeroing memory that is overwritten anyway costs as much as a pass.
template <typename Item, typename KeyFn>
void RadixSort(std::vector<Item>* items, int first_bit, int bits, KeyFn key) {
  constexpr int kDigitBits = 8;
  constexpr std::size_t kBuckets = std::size_t{1} << kDigitBits;
  const std::size_t n = items->size();
  const int digits = (bits + kDigitBits - 1) / kDigitBits;
  std::vector<std::array<std::size_t, kBuckets>> counts(digits);
  for (auto& c : counts) c.fill(0);
  for (const Item& item : *items) {
    const std::uint64_t k = key(item) >> first_bit;
    for (int d = 0; d < digits; ++d) ++counts[d][(k >> (d * kDigitBits)) & (kBuckets - 1)];
  }
  std::unique_ptr<Item[]> scratch;
  Item* from = items->data();
  Item* to = nullptr;
  for (int d = 0; d < digits; ++d) {
    auto& c = counts[d];
    if (std::any_of(c.begin(), c.end(), [n](std::size_t v) { return v == n; })) continue;
    if (to == nullptr) {
      scratch.reset(new Item[n]);
      to = scratch.get();
    }
    std::size_t offset = 0;
    for (std::size_t& v : c) offset += std::exchange(v, offset);
    const int shift = first_bit + d * kDigitBits;
    for (std::size_t i = 0; i < n; ++i) {
      to[c[(key(from[i]) >> shift) & (kBuckets - 1)]++] = from[i];
    }
    std::swap(from, to);
  }
  if (from != items->data()) std::copy(from, from + n, items->data());
}

// Z-order (Morton) code of the cell of `p`, relative to the cell `lo`.
std::uint64_t MortonCode(const Eigen::Vector3f& p, float inv_cell, const CellCoord& lo) {
  const auto x = static_cast<std::uint64_t>(CoordOf(p.x(), inv_cell) - lo[0]);
  const auto y = static_cast<std::uint64_t>(CoordOf(p.y(), inv_cell) - lo[1]);
  const auto z = static_cast<std::uint64_t>(CoordOf(p.z(), inv_cell) - lo[2]);
  return SpreadBits(x) | (SpreadBits(y) << 1) | (SpreadBits(z) << 2);
}

// --- EstimateCellSize ----------------------------------------------------------------------

// Finds, for a few sample points, the exact distance to their nearest neighbour at a positive
// distance, visiting every point of the set only a few times and without a spatial index over
// all of them. Each sample has a search cell edge c (a power of two times a first guess); a
// round indexes the 3x3x3 block of cells of edge c around each pending sample in a small hash
// map, makes one pass over all points to collect those falling into such a block, and then
// checks each sample against its block: a neighbour at distance d <= c is exact (every point
// within c lies in the block); none means c doubles; a block too crowded to scan means c
// halves (unless that level is known to hold nothing, then the block is scanned anyway).
class NearestSpacing {
 public:
  NearestSpacing(const PointSet& set, const Eigen::AlignedBox3f& bounds)
      : set_(set), min_(bounds.min().cast<double>()), extent_(bounds.sizes().maxCoeff()) {
    // Search cells never get finer than extent / 2^20, so block coordinates fit 21 bits.
    search_min_ = extent_ / static_cast<float>(std::int64_t{1} << (kKeyBits - 1));
  }

  // Nearest positive distance of each of `samples` (negative when a sample has none).
  std::vector<float> Run(std::span<const Slot> samples, float first_cell) {
    first_cell_ = first_cell;
    std::vector<Sample> state(samples.size());
    for (std::size_t i = 0; i < samples.size(); ++i) state[i].slot = samples[i];
    std::vector<std::uint32_t> pending;
    for (int round = 0; round <= kMaxRounds; ++round) {
      pending.clear();
      for (std::uint32_t i = 0; i < state.size(); ++i) {
        if (state[i].result == Result::kPending) pending.push_back(i);
      }
      if (pending.empty() || round == kMaxRounds) break;
      RunRound(&state, pending);
    }
    // Whatever the rounds did not settle (rare: extreme gaps in density) is scanned in full.
    const auto positions = set_.positions();
    for (std::uint32_t i : pending) {
      Sample& sample = state[i];
      const Eigen::Vector3f& p = positions[sample.slot];
      float best = kInfinity;
      for (Slot s = 0; s < set_.slot_count(); ++s) {
        if (!set_.is_live(s)) continue;
        const float d2 = (positions[s] - p).squaredNorm();
        if (d2 > 0.0f && d2 < best) best = d2;  // false for NaN
      }
      sample.result = best < kInfinity ? Result::kFound : Result::kNoNeighbour;
      sample.distance = std::sqrt(best);
    }
    std::vector<float> out(state.size(), -1.0f);
    for (std::size_t i = 0; i < state.size(); ++i) {
      if (state[i].result == Result::kFound) out[i] = state[i].distance;
    }
    return out;
  }

 private:
  static constexpr int kMaxRounds = 12;
  // Levels skipped when a block holds nothing but the sample (and its duplicates).
  static constexpr int kEmptyBlockJump = 4;
  // Blocks with more points than this are searched at a finer level instead.
  static constexpr std::size_t kMaxBlockPoints = 4096;
  static constexpr int kFilterBits = 20;
  enum class Result { kPending, kFound, kNoNeighbour };

  struct Sample {
    Slot slot = kNoSlot;
    int level = 0;
    int known_empty = std::numeric_limits<int>::min();  // levels <= this hold no neighbour
    int crowded = std::numeric_limits<int>::max();      // levels >= this overflowed
    bool scan_anyway = false;
    Result result = Result::kPending;
    float distance = 0.0f;
  };

  float CellOf(int level) const {
    const float cell = std::ldexp(first_cell_, level);
    return std::clamp(cell, search_min_, extent_);
  }

  std::array<std::int64_t, 3> BlockCoords(const Eigen::Vector3f& p, double inv_cell) const {
    std::array<std::int64_t, 3> c;
    constexpr double kMax = static_cast<double>((std::int64_t{1} << kKeyBits) - 1);
    for (int a = 0; a < 3; ++a) {
      // p >= min_ (both floats, the difference is exact), so truncation is floor.
      const double v = (static_cast<double>(p[a]) - min_[a]) * inv_cell;
      c[a] = static_cast<std::int64_t>(std::clamp(v, 0.0, kMax));
    }
    return c;
  }

  static std::uint64_t Pack(const std::array<std::int64_t, 3>& c) {
    return static_cast<std::uint64_t>(c[0]) | (static_cast<std::uint64_t>(c[1]) << kKeyBits) |
           (static_cast<std::uint64_t>(c[2]) << (2 * kKeyBits));
  }

  static std::size_t FilterIndex(std::uint64_t key, std::size_t level_index) {
    const std::uint64_t h =
        (key + 0x632be59bd9b4e019ull * (level_index + 1)) * 0x9e3779b97f4a7c15ull;
    return static_cast<std::size_t>(h >> (64 - kFilterBits));
  }

  void RunRound(std::vector<Sample>* state, std::span<const std::uint32_t> pending) {
    const auto positions = set_.positions();
    // The levels searched this round, each with its map from block cell to bucket.
    struct Level {
      int level;
      double inv_cell;
      absl::flat_hash_map<std::uint64_t, std::uint32_t> bucket_of_key;
    };
    std::vector<Level> levels;
    std::vector<bool> filter(std::size_t{1} << kFilterBits, false);
    std::vector<std::uint32_t> blocks(pending.size() * 27, kNone);
    std::uint32_t bucket_count = 0;
    for (std::size_t i = 0; i < pending.size(); ++i) {
      const Sample& sample = (*state)[pending[i]];
      std::size_t li = 0;
      while (li < levels.size() && levels[li].level != sample.level) ++li;
      if (li == levels.size())
        levels.push_back(Level{sample.level, 1.0 / CellOf(sample.level), {}});
      Level& level = levels[li];
      const auto center = BlockCoords(positions[sample.slot], level.inv_cell);
      int k = 0;
      for (int dz = -1; dz <= 1; ++dz) {
        for (int dy = -1; dy <= 1; ++dy) {
          for (int dx = -1; dx <= 1; ++dx, ++k) {
            const std::array<std::int64_t, 3> c{center[0] + dx, center[1] + dy, center[2] + dz};
            if (c[0] < 0 || c[1] < 0 || c[2] < 0) continue;
            const std::uint64_t key = Pack(c);
            auto [it, inserted] = level.bucket_of_key.try_emplace(key, bucket_count);
            if (inserted) {
              ++bucket_count;
              filter[FilterIndex(key, li)] = true;
            }
            blocks[i * 27 + k] = it->second;
          }
        }
      }
    }

    // One pass over every point: which buckets do they fall into?
    std::vector<std::uint32_t> counts(bucket_count, 0);
    std::vector<std::pair<std::uint32_t, Slot>> hits;
    for (Slot s = 0; s < set_.slot_count(); ++s) {
      if (!set_.is_live(s)) continue;
      const Eigen::Vector3f& p = positions[s];
      if (!p.allFinite()) continue;
      for (std::size_t li = 0; li < levels.size(); ++li) {
        const std::uint64_t key = Pack(BlockCoords(p, levels[li].inv_cell));
        if (!filter[FilterIndex(key, li)]) continue;
        const auto it = levels[li].bucket_of_key.find(key);
        if (it == levels[li].bucket_of_key.end()) continue;
        ++counts[it->second];
        hits.emplace_back(it->second, s);
      }
    }
    // Group the hits by bucket.
    std::vector<std::uint32_t> begin(bucket_count + 1, 0);
    for (std::uint32_t b = 0; b < bucket_count; ++b) begin[b + 1] = begin[b] + counts[b];
    std::vector<Slot> members(hits.size());
    {
      std::vector<std::uint32_t> fill(begin.begin(), begin.end() - 1);
      for (const auto& [bucket, slot] : hits) members[fill[bucket]++] = slot;
    }

    for (std::size_t i = 0; i < pending.size(); ++i) {
      Sample& sample = (*state)[pending[i]];
      const float cell = CellOf(sample.level);
      const bool covers_all = cell >= extent_;
      std::size_t total = 0;
      for (int k = 0; k < 27; ++k) {
        if (blocks[i * 27 + k] != kNone) total += counts[blocks[i * 27 + k]];
      }
      if (total > kMaxBlockPoints && !sample.scan_anyway && !covers_all) {
        sample.crowded = sample.level;
        if (sample.level - 1 > sample.known_empty && CellOf(sample.level - 1) < cell) {
          --sample.level;
          continue;
        }
        // The finer level holds nothing (or there is none): scan this crowded block.
      }
      const Eigen::Vector3f& p = positions[sample.slot];
      float best = kInfinity;
      for (int k = 0; k < 27; ++k) {
        const std::uint32_t b = blocks[i * 27 + k];
        if (b == kNone) continue;
        for (std::uint32_t j = begin[b]; j < begin[b + 1]; ++j) {
          const float d2 = (positions[members[j]] - p).squaredNorm();
          if (d2 > 0.0f && d2 < best) best = d2;
        }
      }
      const float d = std::sqrt(best);
      if (best < kInfinity && (covers_all || d <= cell * (1.0f - 1e-4f))) {
        sample.result = Result::kFound;
        sample.distance = d;
        continue;
      }
      if (covers_all) {
        sample.result = Result::kNoNeighbour;  // no other position anywhere
        continue;
      }
      // Nothing within `cell`: go coarser, in a jump when the block is empty, but never onto
      // a level known to be crowded (that one is then scanned anyway).
      sample.known_empty = sample.level;
      const int step = best < kInfinity ? 1 : kEmptyBlockJump;
      sample.level = std::min(sample.level + step, sample.crowded);
      sample.scan_anyway = sample.level >= sample.crowded;
    }
  }

  const PointSet& set_;
  const Eigen::Vector3d min_;
  const float extent_;
  float search_min_ = 0.0f;
  float first_cell_ = 1.0f;
};

}  // namespace

std::vector<Slot> SpatialSlotOrder(const PointSet& set, float cell_size) {
  if (!(cell_size > 0.0f) || !std::isfinite(cell_size)) cell_size = 1.0f;
  const float inv_cell = 1.0f / cell_size;
  const auto positions = set.positions();
  // Cell coordinates relative to the lowest occupied cell, so that the codes use few bits.
  CellCoord lo{kCoordMax, kCoordMax, kCoordMax};
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (!set.is_live(s)) continue;
    for (int a = 0; a < 3; ++a) lo[a] = std::min(lo[a], CoordOf(positions[s][a], inv_cell));
  }
  std::uint64_t all_bits = 0;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (set.is_live(s)) all_bits |= MortonCode(positions[s], inv_cell, lo);
  }
  const int code_bits = std::bit_width(all_bits);
  std::vector<Slot> order;
  order.reserve(set.size());
  if (code_bits <= 32) {
    // Common case: code and slot packed in 8 bytes (ties stay in slot order).
    std::vector<std::uint64_t> items;
    items.reserve(set.size());
    for (Slot s = 0; s < set.slot_count(); ++s) {
      if (set.is_live(s)) items.push_back(MortonCode(positions[s], inv_cell, lo) << 32 | s);
    }
    RadixSort(&items, 32, code_bits, [](std::uint64_t item) { return item; });
    for (std::uint64_t item : items) order.push_back(static_cast<Slot>(item));
  } else {
    struct Keyed {
      std::uint64_t code;
      Slot slot;
    };
    std::vector<Keyed> items;
    items.reserve(set.size());
    for (Slot s = 0; s < set.slot_count(); ++s) {
      if (set.is_live(s)) items.push_back(Keyed{MortonCode(positions[s], inv_cell, lo), s});
    }
    RadixSort(&items, 0, code_bits, [](const Keyed& item) { return item.code; });
    for (const Keyed& item : items) order.push_back(item.slot);
  }
  return order;
}

float EstimateCellSize(const PointSet& set, int samples) {
  constexpr float kFallback = 1.0f;
  if (set.size() < 2) return kFallback;
  const auto positions = set.positions();
  Eigen::AlignedBox3f bounds;
  std::size_t finite = 0;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (!set.is_live(s) || !positions[s].allFinite()) continue;
    bounds.extend(positions[s]);
    ++finite;
  }
  if (finite < 2) return kFallback;
  const float extent = bounds.sizes().maxCoeff();
  if (!(extent > 0.0f) || !std::isfinite(extent)) return kFallback;

  // Evenly strided candidates over the finite live points, in slot order.
  const std::size_t wanted = static_cast<std::size_t>(std::max(1, samples));
  const std::size_t stride = std::max<std::size_t>(1, finite / wanted);
  std::vector<Slot> candidates;
  candidates.reserve(finite / stride + 1);
  std::size_t index = 0;
  for (Slot s = 0; s < set.slot_count(); ++s) {
    if (!set.is_live(s) || !positions[s].allFinite()) continue;
    if (index++ % stride == 0) candidates.push_back(s);
  }

  // First guess of the spacing: the candidates' spacing among themselves, scaled to the full
  // density as on a surface (spacing ~ 1/sqrt(density)). The search corrects a wrong guess.
  float first_cell = extent / std::sqrt(static_cast<float>(finite));
  if (candidates.size() >= 2) {
    KdIndex index_of_candidates;
    if (index_of_candidates.Build(set, candidates).ok()) {
      std::vector<float> among;
      std::vector<Neighbor> nn;
      for (Slot s : candidates) {
        index_of_candidates.Knn(positions[s], 8, &nn);
        for (const Neighbor& m : nn) {
          if (m.dist2 > 0.0f) {
            among.push_back(std::sqrt(m.dist2));
            break;
          }
        }
      }
      if (!among.empty()) {
        auto mid = among.begin() + among.size() / 2;
        std::nth_element(among.begin(), mid, among.end());
        const float scaled =
            3.0f * *mid *
            std::sqrt(static_cast<float>(candidates.size()) / static_cast<float>(finite));
        if (scaled > 0.0f && std::isfinite(scaled)) first_cell = scaled;
      }
    }
  }

  NearestSpacing search(set, bounds);
  const std::vector<float> nearest = search.Run(candidates, first_cell);
  // The first `wanted` candidates (in slot order) that have a neighbour at a positive distance.
  std::vector<float> spacing;
  spacing.reserve(wanted);
  for (float d : nearest) {
    if (spacing.size() == wanted) break;
    if (d > 0.0f) spacing.push_back(d);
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
