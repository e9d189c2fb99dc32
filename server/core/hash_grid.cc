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
#include "server/core/grid_cells.h"

namespace scanclean {
namespace {

using grid_cells::CellCoord;
using grid_cells::CoordOf;
using grid_cells::kCoordMax;
using grid_cells::kCoordMin;
using grid_cells::PackKey;
using grid_cells::UnpackKey;

constexpr std::uint32_t kNone = std::numeric_limits<std::uint32_t>::max();
constexpr float kInfinity = std::numeric_limits<float>::infinity();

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

}  // namespace scanclean
