// The MLS surface and its support grid: MlsSurface's construction from a point set (the
// samples sorted by grid cell, the grid cell chosen from the typical support), the support
// gathers (Gather, the candidate block of a cell, the k nearest samples of the adaptive h),
// the spatial order of queries, and the public accessors.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <utility>

#include "server/core/mls_internal.h"
#include "server/core/parallel.h"
#include "server/core/radix_sort.h"

namespace scanclean {
using namespace mls_internal;  // NOLINT(build/namespaces): the MLS sources' own internals
namespace {

// Ids that tell the surfaces apart in the thread-local block cache.
std::atomic<std::uint64_t> next_surface_id{1};

}  // namespace

void MlsSurface::Impl::BuildGrid(float cell, int threads) {
  const std::size_t n = positions.size();
  bounds.setEmpty();
  for (const Eigen::Vector3f& p : positions) bounds.extend(p);
  grid_origin = bounds.min();
  const float extent = bounds.sizes().maxCoeff();
  const float floor = extent / static_cast<float>(kMaxCoord - 1);
  if (!(cell > 0.0f) || !std::isfinite(cell)) cell = extent > 0.0f ? extent / 64.0f : 1.0f;
  cell_size = std::max({cell, floor, std::numeric_limits<float>::min()});
  inv_cell_size = 1.0f / cell_size;
  if (n < kParallelBuild) threads = 1;
  // The samples sorted by cell (keys ascending, each cell's samples in storage order): a
  // stable radix sort of (dense cell index << 32 | sample), the dense index numbering the
  // cells of the bounds in key order (x fastest, then y, then z).
  for (int a = 0; a < 3; ++a) dims[a] = CellCoord(bounds.max()[a], a) + 1;
  // The dense index must leave the top value free (SpatialOrder's "last").
  dense_cells =
      static_cast<double>(dims[0]) * static_cast<double>(dims[1]) * static_cast<double>(dims[2]) <
      4294967295.0;
  std::vector<std::uint64_t> order(n);
  ParallelFor(n, 1 << 14, threads, nullptr, [&](std::size_t begin, std::size_t end) {
    for (std::size_t i = begin; i < end; ++i) {
      const Eigen::Vector3f& p = positions[i];
      const std::int64_t ix = CellCoord(p.x(), 0), iy = CellCoord(p.y(), 1),
                         iz = CellCoord(p.z(), 2);
      order[i] = dense_cells ? DenseIndex(ix, iy, iz) << 32 | i : KeyOf(ix, iy, iz);
    }
  });
  std::vector<std::uint32_t> sample_of(n);
  cell_keys.clear();
  cell_begin.clear();
  auto add_cell = [&](std::uint64_t key, std::size_t begin) {
    cell_keys.push_back(key);
    cell_begin.push_back(static_cast<std::uint32_t>(begin));
  };
  if (dense_cells) {
    SortByHighWord(&order);
    for (std::size_t t = 0; t < n; ++t) {
      const std::uint64_t index = order[t] >> 32;
      if (t == 0 || index != order[t - 1] >> 32) {
        const std::uint64_t row = index / static_cast<std::uint64_t>(dims[0]);
        add_cell(KeyOf(static_cast<std::int64_t>(index % static_cast<std::uint64_t>(dims[0])),
                       static_cast<std::int64_t>(row % static_cast<std::uint64_t>(dims[1])),
                       static_cast<std::int64_t>(row / static_cast<std::uint64_t>(dims[1]))),
                 t);
      }
      sample_of[t] = static_cast<std::uint32_t>(order[t] & 0xffffffffu);
    }
  } else {
    // Keys too wide for a dense index (a huge extent over a tiny cell): (key, sample) pairs.
    std::vector<std::uint32_t> by_key(n);
    std::iota(by_key.begin(), by_key.end(), 0u);
    std::stable_sort(by_key.begin(), by_key.end(),
                     [&](std::uint32_t a, std::uint32_t b) { return order[a] < order[b]; });
    for (std::size_t t = 0; t < n; ++t) {
      const std::uint64_t key = order[by_key[t]];
      if (t == 0 || key != order[by_key[t - 1]]) add_cell(key, t);
      sample_of[t] = by_key[t];
    }
  }
  cell_begin.push_back(static_cast<std::uint32_t>(n));
  std::vector<Eigen::Vector3f> sorted_positions(n);
  std::vector<Eigen::Vector3f> sorted_normals(normals.empty() ? 0 : n);
  std::vector<Slot> sorted_slots(n);
  xs.resize(n);
  ys.resize(n);
  zs.resize(n);
  ParallelFor(n, 1 << 14, threads, nullptr, [&](std::size_t begin, std::size_t end) {
    for (std::size_t t = begin; t < end; ++t) {
      const std::uint32_t i = sample_of[t];
      const Eigen::Vector3f& p = positions[i];
      sorted_positions[t] = p;
      if (!normals.empty()) sorted_normals[t] = normals[i];
      sorted_slots[t] = slots[i];
      xs[t] = p.x();
      ys[t] = p.y();
      zs[t] = p.z();
    }
  });
  positions.swap(sorted_positions);
  normals.swap(sorted_normals);
  slots.swap(sorted_slots);
}

void MlsSurface::Impl::Gather(const Eigen::Vector3f& center, float radius, Scratch* scratch) const {
  scratch->Clear();
  const float r2 = radius * radius;
  // Branch-free: every candidate is written at the end of the buffers, which advance only
  // past the ones inside the ball.
  auto take = [&](std::uint32_t begin, std::uint32_t end) {
    std::size_t kept = scratch->index.size();
    const std::size_t room = kept + (end - begin) + kLanes;
    scratch->index.resize(room);
    scratch->gx.resize(room);
    scratch->gy.resize(room);
    scratch->gz.resize(room);
    std::uint32_t* index = scratch->index.data();
    float* gx = scratch->gx.data();
    float* gy = scratch->gy.data();
    float* gz = scratch->gz.data();
#if defined(__x86_64__)
    if (kWidestLanes) {
      kept = TakeRange16(xs.data(), ys.data(), zs.data(), begin, end, center, r2, kept, index, gx,
                         gy, gz);
      scratch->index.resize(kept);
      scratch->gx.resize(kept);
      scratch->gy.resize(kept);
      scratch->gz.resize(kept);
      return;
    }
#endif
    for (std::uint32_t i = begin; i < end; ++i) {
      const Eigen::Vector3f d = positions[i] - center;
      index[kept] = i;
      gx[kept] = d.x();
      gy[kept] = d.y();
      gz[kept] = d.z();
      kept += Dist2(d.x(), d.y(), d.z()) <= r2 ? 1 : 0;
    }
    scratch->index.resize(kept);
    scratch->gx.resize(kept);
    scratch->gy.resize(kept);
    scratch->gz.resize(kept);
  };
  std::int64_t lo[3];
  std::int64_t hi[3];
  double visits = 1.0;
  for (int a = 0; a < 3; ++a) {
    lo[a] = CellCoord(center[a] - radius, a);
    hi[a] = CellCoord(center[a] + radius, a);
    visits *= static_cast<double>(hi[a] - lo[a] + 1);
  }
  if (visits > static_cast<double>(cell_begin.size())) {
    take(0, static_cast<std::uint32_t>(positions.size()));
    scratch->Pad(3.0f * radius);
    return;
  }
  // Row by row (fixed y and z): the row's cells within [lo, hi] in x are a run of the
  // key-ordered cells, their samples one run of the storage.
  for (std::int64_t iz = lo[2]; iz <= hi[2]; ++iz) {
    for (std::int64_t iy = lo[1]; iy <= hi[1]; ++iy) {
      const std::uint64_t first = KeyOf(lo[0], iy, iz);
      const std::uint64_t last = KeyOf(hi[0], iy, iz);
      auto at = std::lower_bound(cell_keys.begin(), cell_keys.end(), first);
      auto end = at;
      while (end != cell_keys.end() && *end <= last) ++end;
      if (end == at) continue;
      take(cell_begin[at - cell_keys.begin()], cell_begin[end - cell_keys.begin()]);
    }
  }
  // Pads lie 3 radii from the centre on every axis: outside the cutoff ball of every pass,
  // whose centre stays within the gathered ball.
  scratch->Pad(3.0f * radius);
}

MlsSurface::MlsSurface() : impl_(std::make_unique<Impl>()) {}
MlsSurface::~MlsSurface() = default;
MlsSurface::MlsSurface(MlsSurface&&) noexcept = default;
MlsSurface& MlsSurface::operator=(MlsSurface&&) noexcept = default;

// Somewhat longer than the house limit: the copy of the samples and the choice of the grid
// cell (on a provisional grid, and with h from the data after the scale choice) are one
// sequence over the surface under construction.
absl::StatusOr<MlsSurface> MlsSurface::Build(const PointSet& points, std::span<const Slot> slots,
                                             const MlsOptions& options, int threads) {
  if (absl::Status status = Validate(options); !status.ok()) return status;
  MlsSurface surface;
  Impl& impl = *surface.impl_;
  impl.options = options;
  const auto positions = points.positions();
  const bool with_normals = points.has_normals();
  auto is_sample = [&](Slot slot) {
    return slot < points.slot_count() && points.is_live(slot) && positions[slot].allFinite();
  };
  // In chunks: count the samples of each, then copy each chunk's to its place.
  constexpr std::size_t kChunk = 1 << 14;
  const std::size_t chunks = (slots.size() + kChunk - 1) / kChunk;
  const int copy_threads = slots.size() < kParallelBuild ? 1 : threads;
  std::vector<std::size_t> first(chunks + 1, 0);
  ParallelFor(chunks, 1, copy_threads, nullptr, [&](std::size_t begin, std::size_t end) {
    for (std::size_t c = begin; c < end; ++c) {
      const std::size_t stop = std::min(slots.size(), (c + 1) * kChunk);
      for (std::size_t i = c * kChunk; i < stop; ++i) first[c + 1] += is_sample(slots[i]) ? 1 : 0;
    }
  });
  for (std::size_t c = 0; c < chunks; ++c) first[c + 1] += first[c];
  impl.positions.resize(first[chunks]);
  impl.slots.resize(first[chunks]);
  if (with_normals) impl.normals.resize(first[chunks]);
  ParallelFor(chunks, 1, copy_threads, nullptr, [&](std::size_t begin, std::size_t end) {
    for (std::size_t c = begin; c < end; ++c) {
      const std::size_t stop = std::min(slots.size(), (c + 1) * kChunk);
      std::size_t to = first[c];
      for (std::size_t i = c * kChunk; i < stop; ++i) {
        const Slot slot = slots[i];
        if (!is_sample(slot)) continue;
        impl.positions[to] = positions[slot];
        impl.slots[to] = slot;
        if (with_normals) {
          const Eigen::Vector3f& n = points.normals()[slot];
          impl.normals[to] = n.allFinite() ? n : Eigen::Vector3f::Zero();
        }
        ++to;
      }
    }
  });
  impl.id = next_surface_id.fetch_add(1);
  if (impl.positions.empty()) return surface;
  // Grid cells as wide as the gathered ball of a typical projection, so that the 3x3x3 block
  // around a query's cell holds its support: the global h, or the 90th percentile of the
  // adaptive h of evenly strided samples (their k nearest found on a provisional grid of
  // about four spacings of a surface filling the bounding box).
  double h = options.h;
  if (!(h > 0.0)) {
    Eigen::AlignedBox3f box;
    for (const Eigen::Vector3f& p : impl.positions) box.extend(p);
    const float extent = box.sizes().maxCoeff();
    impl.BuildGrid(4.0f * extent / std::sqrt(static_cast<float>(impl.positions.size())), threads);
    constexpr std::size_t kProbes = 256;
    const std::size_t stride = std::max<std::size_t>(1, impl.positions.size() / kProbes);
    const std::size_t probes = (impl.positions.size() + stride - 1) / stride;
    std::vector<double> means(probes, 0.0);
    std::vector<float> kth_of(probes, 0.0f);
    ParallelFor(probes, 16, threads, nullptr, [&](std::size_t begin, std::size_t end) {
      Scratch& scratch = ThreadScratch();
      for (std::size_t j = begin; j < end; ++j) {
        means[j] = impl.MeanKnnDistance(impl.positions[j * stride], 0.0f, &scratch, &kth_of[j]);
      }
    });
    std::vector<double> hs;
    std::vector<float> kths;
    const bool from_data = !(options.h_scale > 0.0);
    const double factor = from_data ? kFallbackHScale : options.h_scale;
    for (std::size_t j = 0; j < probes; ++j) {
      if (means[j] > 0.0) hs.push_back(factor * means[j]);
      if (kth_of[j] > 0.0f) kths.push_back(kth_of[j]);
    }
    if (!kths.empty()) {
      std::nth_element(kths.begin(), kths.begin() + kths.size() / 2, kths.end());
      impl.knn_reach = 1.5f * kths[kths.size() / 2];
    }
    h = 0.0;
    if (!hs.empty()) {
      const std::size_t p90 = std::min(hs.size() - 1, hs.size() * 9 / 10);
      std::nth_element(hs.begin(), hs.begin() + p90, hs.end());
      h = hs[p90];
    }
    if (from_data && impl.positions.size() >= kMinScaleSamples && h > 0.0) {
      // The probes' projections at the candidate scales use a grid for a middle candidate;
      // the final grid fits the chosen scales.
      impl.BuildGrid(static_cast<float>(1.05 * kGatherSlack * options.cutoff * h), threads);
      impl.ChooseScales(threads);
      if (!impl.field.empty()) {
        std::vector<float> chosen = impl.field.log_h;
        const std::size_t p90 = std::min(chosen.size() - 1, chosen.size() * 9 / 10);
        std::nth_element(chosen.begin(), chosen.begin() + p90, chosen.end());
        h = std::exp(static_cast<double>(chosen[p90]));
      }
    } else if (from_data) {
      impl.scale_report.from_data = true;
    }
  }
  // 5 % wider than the gathered ball, so that a query near its cell's face still has the
  // whole ball inside the block.
  impl.BuildGrid(static_cast<float>(1.05 * kGatherSlack * options.cutoff * h), threads);
  return surface;
}

const MlsOptions& MlsSurface::options() const { return impl_->options; }
const MlsScaleReport& MlsSurface::scale_report() const { return impl_->scale_report; }
double MlsSurface::ChosenH(const Eigen::Vector3f& x) const {
  return impl_->FieldScale() ? impl_->field.At(x) : 0.0;
}

std::size_t MlsSurface::size() const { return impl_->positions.size(); }
const KdIndex& MlsSurface::index() const {
  Impl& impl = *impl_;
  std::call_once(impl.index_once, [&impl] {
    if (impl.slots.empty()) return;
    // The surface's own copy of the samples under their slots (the spans have one length).
    if (!impl.slot_index.Build(impl.positions, impl.slots).ok()) impl.slot_index.Clear();
  });
  return impl.slot_index;
}

std::vector<std::uint32_t> MlsSurface::SpatialOrder(std::span<const Eigen::Vector3f> xs,
                                                    int threads) const {
  const Impl& impl = *impl_;
  // A stable radix sort by the index of the point's grid cell in the dense numbering of the
  // grid's bounds (key order); points off the bounds, non-finite ones, and all points of a
  // grid too wide for a dense numbering keep their input order after them. Linear in the
  // points; any order gives the same projections.
  const std::size_t n = xs.size();
  constexpr std::uint64_t kLast = 0xffffffffu;
  std::vector<std::uint64_t> keys(n);
  ParallelFor(n, 1 << 14, n < kParallelBuild ? 1 : threads, nullptr,
              [&](std::size_t begin, std::size_t end) {
                for (std::size_t i = begin; i < end; ++i) {
                  const Eigen::Vector3f& x = xs[i];
                  // Not contained: off the bounds or not finite.
                  const std::uint64_t key =
                      impl.dense_cells && impl.bounds.contains(x)
                          ? impl.DenseIndex(impl.CellCoord(x.x(), 0), impl.CellCoord(x.y(), 1),
                                            impl.CellCoord(x.z(), 2))
                          : kLast;
                  keys[i] = key << 32 | i;
                }
              });
  SortByHighWord(&keys);
  std::vector<std::uint32_t> order(n);
  for (std::size_t t = 0; t < n; ++t) order[t] = static_cast<std::uint32_t>(keys[t] & kLast);
  return order;
}

float MlsSurface::Impl::BlockFor(const Eigen::Vector3f& x, Scratch* scratch) const {
  Block& block = scratch->block;
  const std::int64_t c[3] = {CellCoord(x.x(), 0), CellCoord(x.y(), 1), CellCoord(x.z(), 2)};
  const std::uint64_t key = KeyOf(c[0], c[1], c[2]);
  if (block.surface_id != id || block.key != key) {
    // Within a row of cells (fixed y and z) the keys ascend with x, so the block's cells of
    // one row are a run of the key-ordered cells and their samples one run of the storage.
    // The run is found from the row's cursor when x advances along the same rows (the usual
    // case in SpatialOrder), else by binary search.
    const bool same_rows =
        block.surface_id == id && (block.key >> kKeyBits) == (key >> kKeyBits) && key > block.key;
    block.surface_id = id;
    block.key = key;
    block.index.clear();
    block.px.clear();
    block.py.clear();
    block.pz.clear();
    const std::uint32_t cells = static_cast<std::uint32_t>(cell_keys.size());
    const std::int64_t x_lo = std::max<std::int64_t>(c[0] - 1, 0);
    const std::int64_t x_hi = std::min<std::int64_t>(c[0] + 1, kMaxCoord);
    for (int dz = -1; dz <= 1; ++dz) {
      for (int dy = -1; dy <= 1; ++dy) {
        const std::int64_t iz = c[2] + dz;
        const std::int64_t iy = c[1] + dy;
        if (std::min(iy, iz) < 0 || std::max(iy, iz) > kMaxCoord) continue;
        const std::uint64_t first = KeyOf(x_lo, iy, iz);
        const std::uint64_t last = KeyOf(x_hi, iy, iz);
        std::uint32_t& cursor = block.row_cursor[3 * (dz + 1) + dy + 1];
        std::uint32_t at = 0;
        if (same_rows && cursor <= cells && (cursor == 0 || cell_keys[cursor - 1] < first)) {
          at = cursor;
          for (int step = 0; at < cells && cell_keys[at] < first; ++step, ++at) {
            if (step == 8) {
              at = static_cast<std::uint32_t>(
                  std::lower_bound(cell_keys.begin() + at, cell_keys.end(), first) -
                  cell_keys.begin());
              break;
            }
          }
        } else {
          at = static_cast<std::uint32_t>(
              std::lower_bound(cell_keys.begin(), cell_keys.end(), first) - cell_keys.begin());
        }
        cursor = at;
        std::uint32_t end = at;
        while (end < cells && cell_keys[end] <= last) ++end;
        if (end == at) continue;
        const std::uint32_t begin_sample = cell_begin[at];
        const std::uint32_t end_sample = cell_begin[end];
        const std::size_t size = block.index.size();
        const std::size_t count = end_sample - begin_sample;
        block.index.resize(size + count);
        std::iota(block.index.begin() + static_cast<std::ptrdiff_t>(size), block.index.end(),
                  begin_sample);
        block.px.insert(block.px.end(), xs.begin() + begin_sample, xs.begin() + end_sample);
        block.py.insert(block.py.end(), ys.begin() + begin_sample, ys.begin() + end_sample);
        block.pz.insert(block.pz.end(), zs.begin() + begin_sample, zs.begin() + end_sample);
      }
    }
    for (int a = 0; a < 3; ++a) {
      block.lo[a] = grid_origin[a] + static_cast<float>(c[a] - 1) * cell_size;
      block.hi[a] = grid_origin[a] + static_cast<float>(c[a] + 2) * cell_size;
    }
  }
  // A query clamped into the grid (outside it) lies outside the box: no guaranteed ball. The
  // cell bounds are shrunk by 1 % of a cell against the rounding of the cell coordinates.
  const float slack = 0.01f * cell_size;
  return std::min((x - block.lo).minCoeff(), (block.hi - x).minCoeff()) - slack;
}

double MlsSurface::Impl::MeanKnnDistance(const Eigen::Vector3f& x, float covered, Scratch* scratch,
                                         float* kth, bool prefiltered) const {
  const std::size_t k = static_cast<std::size_t>(options.k);
  Buffer<float>& knn = scratch->knn;
  if (!prefiltered) knn.clear();
  // The samples of the block within a radius r <= covered: every sample within r of x, so the
  // k nearest when there are at least k. First the usual reach, then the whole ball.
  auto from_block = [&](float r) {
    const Block& block = scratch->block;
    const float r2 = r * r;
    const std::size_t n = block.d2.size();
    knn.resize(n);
    std::size_t kept = 0;
    for (std::size_t i = 0; i < n; ++i) {
      knn[kept] = block.d2[i];
      kept += block.d2[i] <= r2 ? 1 : 0;
    }
    knn.resize(kept);
  };
  if (covered > 0.0f) {
    if (!prefiltered && knn_reach > 0.0f && knn_reach < covered) from_block(knn_reach);
    if (knn.size() < k) from_block(covered);
  }
  if (knn.size() < k) {
    // Widening gathers until the ball holds k samples or every sample.
    const float reach = (x - bounds.center()).norm() + 0.5f * bounds.diagonal().norm();
    float radius = std::max(covered, cell_size);
    for (;;) {
      Gather(x, radius, scratch);
      if (scratch->size() >= k || radius >= reach) break;
      radius *= 2.0f;
    }
    knn.clear();
    for (std::size_t i = 0; i < scratch->size(); ++i) {
      knn.push_back(Dist2(scratch->gx[i], scratch->gy[i], scratch->gz[i]));
    }
  }
  if (knn.empty()) return 0.0;
  const std::size_t m = std::min(k, knn.size());
  // The m smallest, ascending (the same values whichever way they are found).
  const float* nearest = knn.data();
#if defined(__x86_64__)
  if (kWideLanes && knn.size() <= kRankMax) {
    const std::size_t n = knn.size();
    knn.resize(n + m);
    float* ranked = knn.data() + n;
    SmallestSorted8(knn.data(), n, m, ranked);
    nearest = ranked;
  } else
#endif
  {
    if (m < knn.size()) {
      std::nth_element(knn.begin(), knn.begin() + static_cast<std::ptrdiff_t>(m - 1), knn.end());
    }
    std::sort(knn.begin(), knn.begin() + static_cast<std::ptrdiff_t>(m));
  }
  double sum = 0.0;
  for (std::size_t i = 0; i < m; ++i) sum += std::sqrt(static_cast<double>(nearest[i]));
  if (kth != nullptr) *kth = std::sqrt(nearest[m - 1]);
  return sum / static_cast<double>(m);
}

MlsProjection MlsSurface::Project(const Eigen::Vector3f& x,
                                  const std::optional<Eigen::Vector3f>& hint) const {
  return impl_->Project(x, hint);
}

}  // namespace scanclean
