#include "server/core/mls.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <mutex>
#include <numeric>
#include <utility>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/str_format.h"
#include "server/core/parallel.h"

namespace scanclean {
namespace {

// A neighbourhood whose spread (largest covariance eigenvalue) is below this fraction of h^2
// is treated as coincident samples.
constexpr double kCoincidentRatio = 1e-12;
// Middle eigenvalue below this fraction of the largest: collinear samples, no plane.
constexpr double kCollinearRatio = 1e-10;
// Below this ratio of the middle to the largest eigenvalue the closed-form 3x3 solver is not
// trusted and the iterative one is used (cf. plane_fit.cc).
constexpr double kDirectSolverFloor = 1e-5;
// Samples are gathered once within this multiple of the cutoff radius and reused while the
// reference point x_r stays inside the gathered ball.
constexpr float kGatherSlack = 1.15f;
// Aitken steps of the reference-plane iteration: at most this many times the last step.
constexpr double kMaxAitkenFactor = 4.0;
// Polynomial fit: smallest pivot of the (scaled) normal equations relative to the largest
// below which the fit counts as ill-conditioned.
constexpr double kPivotRatio = 1e-7;
// Polynomial fit: the origin of the (u, v) parameterisation lies more than this many weighted
// standard deviations from the weighted mean of the samples: the neighbourhood is one-sided
// and the quadratic would extrapolate.
constexpr double kOneSidedSigma = 2.5;

// Flips `v` so that its largest-magnitude component is positive (deterministic sign).
Eigen::Vector3d CanonicalSign(const Eigen::Vector3d& v) {
  int axis = 0;
  for (int i = 1; i < 3; ++i) {
    if (std::abs(v[i]) > std::abs(v[axis])) axis = i;
  }
  return v[axis] < 0.0 ? Eigen::Vector3d(-v) : v;
}

// The candidate block of one grid cell: the samples of the 3x3x3 cells around it, in cell key
// order (z, then y, then x) and storage order within a cell, i.e. the order of Gather.
struct Block {
  std::uint64_t surface_id = 0;  // 0: empty
  std::uint64_t key = 0;
  // Every sample within the box [lo, hi] is in the block (the centre cell grown by one cell).
  Eigen::Vector3f lo = Eigen::Vector3f::Zero();
  Eigen::Vector3f hi = Eigen::Vector3f::Zero();
  std::vector<std::uint32_t> index;
  std::vector<float> px, py, pz;
  std::vector<float> d2;  // per query: squared distances to x
};

// The squared length of (dx, dy, dz), in one fixed evaluation order for every gather path.
inline float Dist2(float dx, float dy, float dz) { return dx * dx + dy * dy + dz * dz; }

// Ids that tell the surfaces apart in the thread-local block cache.
std::atomic<std::uint64_t> next_surface_id{1};

// Per-thread scratch of Project, so that a projection allocates nothing once warm.
// The gathered support is kept as structure-of-arrays offsets from the gather centre, so that
// the weight and moment passes run as vectorised Eigen array expressions.
struct Scratch {
  std::vector<std::uint32_t> index;  // sample indices of the current gather
  std::vector<float> gx, gy, gz;     // their offsets from the gather centre
  std::vector<float> dx, dy, dz, w;  // per pass: offsets from x_r, then weights
  std::vector<float> u, v, f;        // the polynomial pass: plane coordinates
  std::vector<float> knn;            // candidate squared distances of the adaptive h
  Block block;

  std::size_t size() const { return index.size(); }
  void Clear() {
    index.clear();
    gx.clear();
    gy.clear();
    gz.clear();
  }
  void ResizePass(std::size_t n) {
    dx.resize(n);
    dy.resize(n);
    dz.resize(n);
    w.resize(n);
  }
};

using FloatArray = Eigen::Map<Eigen::ArrayXf>;

FloatArray ArrayOf(std::vector<float>& v) {
  return FloatArray(v.data(), static_cast<Eigen::Index>(v.size()));
}

Scratch& ThreadScratch() {
  thread_local Scratch scratch;
  return scratch;
}

}  // namespace

absl::Status Validate(const MlsOptions& options) {
  if (options.degree != 1 && options.degree != 2) {
    return absl::InvalidArgumentError(
        absl::StrFormat("mls degree must be 1 or 2, got %d", options.degree));
  }
  if (!std::isfinite(options.h) || options.h < 0.0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("mls h must be >= 0 (0 = adaptive) and finite, got %g", options.h));
  }
  if (!std::isfinite(options.h_scale) || !(options.h_scale > 0.0) || options.h_scale > 100.0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("mls h_scale must be in (0, 100], got %g", options.h_scale));
  }
  if (options.k < MlsOptions::kMinK || options.k > MlsOptions::kMaxK) {
    return absl::InvalidArgumentError(absl::StrFormat("mls k must be in [%d, %d], got %d",
                                                      MlsOptions::kMinK, MlsOptions::kMaxK,
                                                      options.k));
  }
  if (!std::isfinite(options.cutoff) || options.cutoff < 1.0 || options.cutoff > 6.0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("mls cutoff must be in [1, 6], got %g", options.cutoff));
  }
  if (options.max_iterations < 1 || options.max_iterations > 1000) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "mls max_iterations must be in [1, 1000], got %d", options.max_iterations));
  }
  if (!std::isfinite(options.tolerance) || !(options.tolerance > 0.0) ||
      options.tolerance >= 1.0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("mls tolerance must be in (0, 1), got %g", options.tolerance));
  }
  return absl::OkStatus();
}

void MlsStats::Add(MlsOutcome outcome) {
  switch (outcome) {
    case MlsOutcome::kProjected:
      ++projected;
      break;
    case MlsOutcome::kNotConverged:
      ++not_converged;
      break;
    case MlsOutcome::kPlaneFallback:
      ++plane_fallback;
      break;
    case MlsOutcome::kUnchanged:
      ++unchanged;
      break;
  }
}

void MlsStats::Merge(const MlsStats& other) {
  projected += other.projected;
  not_converged += other.not_converged;
  plane_fallback += other.plane_fallback;
  unchanged += other.unchanged;
}

struct MlsSurface::Impl {
  MlsOptions options;
  std::uint64_t id = 0;
  std::once_flag index_once;
  // Samples sorted by grid cell (ties in a fixed order), so that a cell's samples are
  // contiguous.
  std::vector<Eigen::Vector3f> positions;
  std::vector<Eigen::Vector3f> normals;  // empty when the set has none
  std::vector<Slot> slots;
  // The samples under their PointSet slots (Neighbor::slot = slot): the adaptive-h queries
  // and index().
  KdIndex slot_index;  // built by index() on first use
  // A uniform grid over the samples for the support gathers: cell c holds
  // positions[cell_begin[c], cell_begin[c + 1]).
  Eigen::AlignedBox3f bounds;
  Eigen::Vector3f grid_origin = Eigen::Vector3f::Zero();
  float cell_size = 1.0f;
  float inv_cell_size = 1.0f;
  // Adaptive h: a radius that usually holds the k nearest samples (1.5x the median distance
  // of the probes' k-th neighbour), tried first; 0 when unknown.
  float knn_reach = 0.0f;
  absl::flat_hash_map<std::uint64_t, std::uint32_t> cell_of_key;
  std::vector<std::uint32_t> cell_begin;

  std::uint64_t KeyOf(std::int64_t ix, std::int64_t iy, std::int64_t iz) const {
    return static_cast<std::uint64_t>(ix) | (static_cast<std::uint64_t>(iy) << kKeyBits) |
           (static_cast<std::uint64_t>(iz) << (2 * kKeyBits));
  }
  std::int64_t CellCoord(float value, int axis) const {
    const float c = std::floor((value - grid_origin[axis]) * inv_cell_size);
    if (!(c > 0.0f)) return 0;
    return c >= static_cast<float>(kMaxCoord) ? kMaxCoord : static_cast<std::int64_t>(c);
  }
  void BuildGrid(float cell);
  // The samples within `radius` of `center`, in a fixed order, into the scratch buffers.
  void Gather(const Eigen::Vector3f& center, float radius, Scratch* scratch) const;
  // The candidate block of x's cell into scratch->block (kept when it is already there);
  // returns the radius of the ball around x whose samples are all in the block (<= 0: none).
  float BlockFor(const Eigen::Vector3f& x, Scratch* scratch) const;
  // The mean distance from x to its min(k, samples) nearest samples (0 without samples), from
  // the block when its guaranteed ball holds k of them, else from widening gathers. With
  // `kth`, the distance of the k-th (or farthest) of them.
  double MeanKnnDistance(const Eigen::Vector3f& x, float covered, Scratch* scratch,
                         float* kth = nullptr) const;
  MlsProjection Project(const Eigen::Vector3f& x, const std::optional<Eigen::Vector3f>& hint) const;

  static constexpr int kKeyBits = 21;
  static constexpr std::int64_t kMaxCoord = (std::int64_t{1} << kKeyBits) - 1;
};

void MlsSurface::Impl::BuildGrid(float cell) {
  const std::size_t n = positions.size();
  bounds.setEmpty();
  for (const Eigen::Vector3f& p : positions) bounds.extend(p);
  grid_origin = bounds.min();
  const float extent = bounds.sizes().maxCoeff();
  const float floor = extent / static_cast<float>(kMaxCoord - 1);
  if (!(cell > 0.0f) || !std::isfinite(cell)) cell = extent > 0.0f ? extent / 64.0f : 1.0f;
  cell_size = std::max({cell, floor, std::numeric_limits<float>::min()});
  inv_cell_size = 1.0f / cell_size;
  std::vector<std::pair<std::uint64_t, std::uint32_t>> keyed(n);
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Vector3f& p = positions[i];
    keyed[i] = {KeyOf(CellCoord(p.x(), 0), CellCoord(p.y(), 1), CellCoord(p.z(), 2)),
                static_cast<std::uint32_t>(i)};
  }
  std::sort(keyed.begin(), keyed.end());
  std::vector<Eigen::Vector3f> sorted_positions(n);
  std::vector<Eigen::Vector3f> sorted_normals(normals.empty() ? 0 : n);
  std::vector<Slot> sorted_slots(n);
  cell_begin.clear();
  cell_of_key.clear();
  for (std::size_t i = 0; i < n; ++i) {
    const std::uint32_t from = keyed[i].second;
    sorted_positions[i] = positions[from];
    if (!normals.empty()) sorted_normals[i] = normals[from];
    sorted_slots[i] = slots[from];
    if (i == 0 || keyed[i].first != keyed[i - 1].first) {
      cell_of_key.emplace(keyed[i].first, static_cast<std::uint32_t>(cell_begin.size()));
      cell_begin.push_back(static_cast<std::uint32_t>(i));
    }
  }
  cell_begin.push_back(static_cast<std::uint32_t>(n));
  positions.swap(sorted_positions);
  normals.swap(sorted_normals);
  slots.swap(sorted_slots);
}

void MlsSurface::Impl::Gather(const Eigen::Vector3f& center, float radius,
                              Scratch* scratch) const {
  scratch->Clear();
  const float r2 = radius * radius;
  // Branch-free: every candidate is written at the end of the buffers, which advance only
  // past the ones inside the ball.
  auto take = [&](std::uint32_t begin, std::uint32_t end) {
    std::size_t kept = scratch->index.size();
    const std::size_t room = kept + (end - begin);
    scratch->index.resize(room);
    scratch->gx.resize(room);
    scratch->gy.resize(room);
    scratch->gz.resize(room);
    std::uint32_t* index = scratch->index.data();
    float* gx = scratch->gx.data();
    float* gy = scratch->gy.data();
    float* gz = scratch->gz.data();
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
    return;
  }
  for (std::int64_t iz = lo[2]; iz <= hi[2]; ++iz) {
    for (std::int64_t iy = lo[1]; iy <= hi[1]; ++iy) {
      for (std::int64_t ix = lo[0]; ix <= hi[0]; ++ix) {
        const auto it = cell_of_key.find(KeyOf(ix, iy, iz));
        if (it == cell_of_key.end()) continue;
        take(cell_begin[it->second], cell_begin[it->second + 1]);
      }
    }
  }
}

MlsSurface::MlsSurface() : impl_(std::make_unique<Impl>()) {}
MlsSurface::~MlsSurface() = default;
MlsSurface::MlsSurface(MlsSurface&&) noexcept = default;
MlsSurface& MlsSurface::operator=(MlsSurface&&) noexcept = default;

absl::StatusOr<MlsSurface> MlsSurface::Build(const PointSet& points, std::span<const Slot> slots,
                                             const MlsOptions& options) {
  if (absl::Status status = Validate(options); !status.ok()) return status;
  MlsSurface surface;
  Impl& impl = *surface.impl_;
  impl.options = options;
  impl.positions.reserve(slots.size());
  impl.slots.reserve(slots.size());
  const auto positions = points.positions();
  const bool with_normals = points.has_normals();
  if (with_normals) impl.normals.reserve(slots.size());
  for (Slot slot : slots) {
    if (slot >= points.slot_count() || !points.is_live(slot)) continue;
    const Eigen::Vector3f& p = positions[slot];
    if (!p.allFinite()) continue;
    impl.positions.push_back(p);
    impl.slots.push_back(slot);
    if (with_normals) {
      const Eigen::Vector3f& n = points.normals()[slot];
      impl.normals.push_back(n.allFinite() ? n : Eigen::Vector3f::Zero());
    }
  }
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
    impl.BuildGrid(4.0f * extent / std::sqrt(static_cast<float>(impl.positions.size())));
    constexpr std::size_t kProbes = 256;
    const std::size_t stride = std::max<std::size_t>(1, impl.positions.size() / kProbes);
    std::vector<double> hs;
    std::vector<float> kths;
    Scratch& scratch = ThreadScratch();
    for (std::size_t i = 0; i < impl.positions.size(); i += stride) {
      float kth = 0.0f;
      const double mean = impl.MeanKnnDistance(impl.positions[i], 0.0f, &scratch, &kth);
      if (mean > 0.0) hs.push_back(options.h_scale * mean);
      if (kth > 0.0f) kths.push_back(kth);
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
  }
  // 5 % wider than the gathered ball, so that a query near its cell's face still has the
  // whole ball inside the block.
  impl.BuildGrid(static_cast<float>(1.05 * kGatherSlack * options.cutoff * h));
  return surface;
}

const MlsOptions& MlsSurface::options() const { return impl_->options; }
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

std::vector<std::uint32_t> MlsSurface::SpatialOrder(std::span<const Eigen::Vector3f> xs) const {
  const Impl& impl = *impl_;
  std::vector<std::pair<std::uint64_t, std::uint32_t>> keyed(xs.size());
  for (std::size_t i = 0; i < xs.size(); ++i) {
    const Eigen::Vector3f& x = xs[i];
    const std::uint64_t key =
        x.allFinite() ? impl.KeyOf(impl.CellCoord(x.x(), 0), impl.CellCoord(x.y(), 1),
                                   impl.CellCoord(x.z(), 2))
                      : 0;
    keyed[i] = {key, static_cast<std::uint32_t>(i)};
  }
  std::sort(keyed.begin(), keyed.end());
  std::vector<std::uint32_t> order(xs.size());
  for (std::size_t i = 0; i < xs.size(); ++i) order[i] = keyed[i].second;
  return order;
}

float MlsSurface::Impl::BlockFor(const Eigen::Vector3f& x, Scratch* scratch) const {
  Block& block = scratch->block;
  const std::int64_t c[3] = {CellCoord(x.x(), 0), CellCoord(x.y(), 1), CellCoord(x.z(), 2)};
  const std::uint64_t key = KeyOf(c[0], c[1], c[2]);
  if (block.surface_id != id || block.key != key) {
    block.surface_id = id;
    block.key = key;
    block.index.clear();
    block.px.clear();
    block.py.clear();
    block.pz.clear();
    for (std::int64_t iz = c[2] - 1; iz <= c[2] + 1; ++iz) {
      for (std::int64_t iy = c[1] - 1; iy <= c[1] + 1; ++iy) {
        for (std::int64_t ix = c[0] - 1; ix <= c[0] + 1; ++ix) {
          if (std::min({ix, iy, iz}) < 0 || std::max({ix, iy, iz}) > kMaxCoord) continue;
          const auto it = cell_of_key.find(KeyOf(ix, iy, iz));
          if (it == cell_of_key.end()) continue;
          for (std::uint32_t i = cell_begin[it->second]; i < cell_begin[it->second + 1]; ++i) {
            block.index.push_back(i);
            block.px.push_back(positions[i].x());
            block.py.push_back(positions[i].y());
            block.pz.push_back(positions[i].z());
          }
        }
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

double MlsSurface::Impl::MeanKnnDistance(const Eigen::Vector3f& x, float covered,
                                         Scratch* scratch, float* kth) const {
  const std::size_t k = static_cast<std::size_t>(options.k);
  std::vector<float>& knn = scratch->knn;
  knn.clear();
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
    if (knn_reach > 0.0f && knn_reach < covered) from_block(knn_reach);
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
  std::partial_sort(knn.begin(), knn.begin() + static_cast<std::ptrdiff_t>(m), knn.end());
  double sum = 0.0;
  for (std::size_t i = 0; i < m; ++i) sum += std::sqrt(static_cast<double>(knn[i]));
  if (kth != nullptr) *kth = std::sqrt(knn[m - 1]);
  return sum / static_cast<double>(m);
}

MlsProjection MlsSurface::Project(const Eigen::Vector3f& x,
                                  const std::optional<Eigen::Vector3f>& hint) const {
  return impl_->Project(x, hint);
}

namespace {

// Weights of the gathered samples for a pass centred at `xr` (offset `o` from the gather
// centre): scratch dx/dy/dz receive the offsets from x_r, w the Gaussian weights (0 beyond the
// cutoff). Returns the number of samples within the cutoff.
int WeighPass(const Eigen::Vector3f& o, float cutoff2, float neg_inv_h2, Scratch* scratch) {
  scratch->ResizePass(scratch->size());
  FloatArray dx = ArrayOf(scratch->dx);
  FloatArray dy = ArrayOf(scratch->dy);
  FloatArray dz = ArrayOf(scratch->dz);
  FloatArray w = ArrayOf(scratch->w);
  dx = ArrayOf(scratch->gx) - o.x();
  dy = ArrayOf(scratch->gy) - o.y();
  dz = ArrayOf(scratch->gz) - o.z();
  w = dx.square() + dy.square() + dz.square();
  // Only the samples within the cutoff count; the others get weight 0 (exp(-inf)). A plain
  // loop of selects, which the compiler turns into branch-free code (Eigen 3.4 does not
  // vectorise a select).
  int samples = 0;
  constexpr float kInf = std::numeric_limits<float>::infinity();
  float* d2 = scratch->w.data();
  const std::size_t n = scratch->w.size();
  for (std::size_t i = 0; i < n; ++i) {
    const bool inside = d2[i] <= cutoff2;
    samples += inside ? 1 : 0;
    d2[i] = inside ? d2[i] * neg_inv_h2 : -kInf;
  }
  w = w.exp();
  return samples;
}

}  // namespace

MlsProjection MlsSurface::Impl::Project(const Eigen::Vector3f& x,
                                        const std::optional<Eigen::Vector3f>& hint) const {
  MlsProjection result;
  result.position = x;
  Eigen::Vector3f hint_unit = Eigen::Vector3f::Zero();
  if (hint.has_value() && hint->allFinite() && hint->squaredNorm() > 0.0f) {
    hint_unit = hint->normalized();
  }
  result.normal = hint_unit;
  if (!x.allFinite() || positions.empty()) return result;

  Scratch& scratch = ThreadScratch();

  // The candidate block of x's cell and the squared distances of its samples to x.
  const float covered = BlockFor(x, &scratch);
  {
    Block& block = scratch.block;
    const std::size_t n = block.index.size();
    block.d2.resize(n);
    for (std::size_t i = 0; i < n; ++i) {
      block.d2[i] = Dist2(block.px[i] - x.x(), block.py[i] - x.y(), block.pz[i] - x.z());
    }
  }

  // Scale h: global, or h_scale times the mean distance to the k nearest samples.
  double h = options.h;
  if (!(h > 0.0)) h = options.h_scale * MeanKnnDistance(x, covered, &scratch);
  if (!(h > 0.0) || !std::isfinite(h)) return result;  // all k nearest coincide with x
  result.h = static_cast<float>(h);
  const float neg_inv_h2 = static_cast<float>(-1.0 / (h * h));
  const float cutoff = static_cast<float>(options.cutoff * h);
  const float cutoff2 = cutoff * cutoff;
  const float gather_radius = kGatherSlack * cutoff;

  // The support is gathered once around x and again only when x_r leaves the gathered ball:
  // from the block when its guaranteed ball around the centre holds the gathered one (the
  // same samples in the same order as Gather), else from the grid.
  auto gather = [&](const Eigen::Vector3f& center) {
    const Block& block = scratch.block;
    const float cover = std::min((center - block.lo).minCoeff(), (block.hi - center).minCoeff()) -
                        0.01f * cell_size;
    if (gather_radius > cover) {
      Gather(center, gather_radius, &scratch);
      return;
    }
    const float r2 = gather_radius * gather_radius;
    const std::size_t n = block.index.size();
    scratch.index.resize(n);
    scratch.gx.resize(n);
    scratch.gy.resize(n);
    scratch.gz.resize(n);
    std::size_t kept = 0;
    for (std::size_t i = 0; i < n; ++i) {
      const float dx = block.px[i] - center.x();
      const float dy = block.py[i] - center.y();
      const float dz = block.pz[i] - center.z();
      scratch.index[kept] = block.index[i];
      scratch.gx[kept] = dx;
      scratch.gy[kept] = dy;
      scratch.gz[kept] = dz;
      kept += Dist2(dx, dy, dz) <= r2 ? 1 : 0;
    }
    scratch.index.resize(kept);
    scratch.gx.resize(kept);
    scratch.gy.resize(kept);
    scratch.gz.resize(kept);
  };
  Eigen::Vector3d gather_center = x.cast<double>();
  gather(x);
  auto offset_from_gather = [&](const Eigen::Vector3d& xr) -> Eigen::Vector3f {
    if ((xr - gather_center).norm() + cutoff > gather_radius) {
      gather_center = xr;
      gather(xr.cast<float>());
    }
    return (xr - gather_center).cast<float>();
  };

  // Reference plane H (paper §4.2): weighted least squares with weights centred at x_r, the
  // projection of x onto H, iterated from x_r = x until x_r stops moving. H passes through
  // the weighted mean of the samples; its normal is the weighted covariance's smallest
  // eigenvector.
  //
  // The iteration converges linearly: with noise comparable to h the distance d of x from H
  // shrinks its error by a nearly constant factor q per step (0.6 for noise sigma ~ h), which
  // would take 10-15 planes. After every two plain steps from x_r = x - d0 n, giving d1 and
  // d2, x_r jumps to Aitken's extrapolation d2 + (d2 - d1) q / (1 - q), q = (d2 - d1) /
  // (d1 - d0), when 0 < q < 1 (the factor q / (1 - q) capped at kMaxAitkenFactor). Convergence
  // is only ever declared on a plain step, so the result is the same fixed point.
  const Eigen::Vector3d xd = x.cast<double>();
  Eigen::Vector3d xr = xd;
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
  bool converged = false;
  // Where the weights in the scratch buffers are centred, and how many samples they hold.
  Eigen::Vector3d weighed_at = xr;
  int weighed_samples = 0;
  double history[3] = {0.0, 0.0, 0.0};  // d of the last plain steps, from the last jump
  int plain_steps = 0;
  for (int iteration = 1; iteration <= options.max_iterations; ++iteration) {
    const Eigen::Vector3f o = offset_from_gather(xr);
    const int samples = WeighPass(o, cutoff2, neg_inv_h2, &scratch);
    weighed_at = xr;
    weighed_samples = samples;
    result.iterations = iteration;
    result.samples = samples;
    if (samples < 3) return result;
    const FloatArray dx = ArrayOf(scratch.dx);
    const FloatArray dy = ArrayOf(scratch.dy);
    const FloatArray dz = ArrayOf(scratch.dz);
    const FloatArray w = ArrayOf(scratch.w);
    const double total = w.sum();
    if (!(total > 0.0)) return result;
    const Eigen::Vector3d mean =
        Eigen::Vector3d((w * dx).sum(), (w * dy).sum(), (w * dz).sum()) / total;
    const double sxx = (w * dx * dx).sum();
    const double sxy = (w * dx * dy).sum();
    const double sxz = (w * dx * dz).sum();
    const double syy = (w * dy * dy).sum();
    const double syz = (w * dy * dz).sum();
    const double szz = (w * dz * dz).sum();
    Eigen::Matrix3d cov;
    cov << sxx, sxy, sxz, sxy, syy, syz, sxz, syz, szz;
    cov = cov / total - mean * mean.transpose();
    const double scale = cov.cwiseAbs().maxCoeff();
    if (!(scale > kCoincidentRatio * h * h) || !std::isfinite(scale)) return result;
    const Eigen::Matrix3d scaled = cov / scale;
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> solver;
    solver.computeDirect(scaled);
    if (!(solver.eigenvalues()[1] > kDirectSolverFloor * solver.eigenvalues()[2])) {
      solver.compute(scaled);
    }
    const Eigen::Vector3d eig = solver.eigenvalues().cwiseMax(0.0);
    if (!(eig[1] > kCollinearRatio * eig[2])) return result;  // collinear: no plane
    normal = CanonicalSign(solver.eigenvectors().col(0).normalized());
    if (!normal.allFinite()) return result;
    const Eigen::Vector3d centroid = xr + mean;
    const double d = normal.dot(xd - centroid);
    const Eigen::Vector3d next = xd - d * normal;
    const double move = (next - xr).norm();
    xr = next;
    if (move < options.tolerance * h) {
      converged = true;
      break;
    }
    history[++plain_steps] = d;
    if (plain_steps == 2) {
      const double step1 = history[1] - history[0];
      const double step2 = history[2] - history[1];
      const double q = step1 != 0.0 ? step2 / step1 : 0.0;
      if (q > -1.0 && q < 1.0) {
        const double jump = history[2] + step2 * std::min(q / (1.0 - q), kMaxAitkenFactor);
        xr = xd - jump * normal;
        history[0] = jump;
      } else {
        history[0] = history[2];
      }
      plain_steps = 0;
    }
  }

  // Tangent frame of H.
  int least = 0;
  for (int i = 1; i < 3; ++i) {
    if (std::abs(normal[i]) < std::abs(normal[least])) least = i;
  }
  const Eigen::Vector3d axis = Eigen::Vector3d::Unit(least);
  const Eigen::Vector3d eu = (axis - axis.dot(normal) * normal).normalized();
  const Eigen::Vector3d ev = normal.cross(eu);

  // The weighted moments of the polynomial fit over (u, v) / h and the weighted mean sample
  // normal (orientation only). Converged, x_r moved by less than tolerance * h since the last
  // weighing: those weights are reused (the fit's offsets are taken from the final x_r), which
  // shifts the weight centre by at most tolerance * h and saves a pass. Otherwise the samples
  // are weighed again at the final x_r.
  int samples = weighed_samples;
  if (!converged) {
    const Eigen::Vector3f o = offset_from_gather(xr);
    samples = WeighPass(o, cutoff2, neg_inv_h2, &scratch);
    weighed_at = xr;
  }
  const Eigen::Vector3d shift = xr - weighed_at;  // final x_r relative to the weight centre
  result.samples = samples;
  const FloatArray w = ArrayOf(scratch.w);
  const double total = samples > 0 ? static_cast<double>(w.sum()) : 0.0;
  if (samples < 3 || !(total > 0.0)) {
    // The final x_r moved away from every sample (a far-off x): keep x.
    result.position = x;
    result.normal = hint_unit;
    return result;
  }
  Eigen::Vector3d reference = hint_unit.cast<double>();
  if (reference.squaredNorm() == 0.0 && !normals.empty()) {
    Eigen::Vector3d normal_sum = Eigen::Vector3d::Zero();
    for (std::size_t i = 0; i < scratch.size(); ++i) {
      if (scratch.w[i] > 0.0f) normal_sum += scratch.w[i] * normals[scratch.index[i]].cast<double>();
    }
    if (normal_sum.allFinite()) reference = normal_sum;
  }
  auto orient = [&](Eigen::Vector3d n) {
    if (reference.squaredNorm() > 0.0 && n.dot(reference) < 0.0) n = -n;
    return n;
  };

  // Plane result (degree 1, or the fallback of degree 2).
  auto plane_result = [&](MlsOutcome outcome) {
    result.position = xr.cast<float>();
    result.normal = orient(normal).cast<float>();
    result.outcome = outcome;
    return result;
  };
  if (options.degree == 1) {
    return plane_result(converged ? MlsOutcome::kProjected : MlsOutcome::kNotConverged);
  }
  if (samples < 6) return plane_result(MlsOutcome::kPlaneFallback);

  // Plane coordinates (u, v) / h and heights f of the samples.
  const std::size_t n = scratch.size();
  scratch.u.resize(n);
  scratch.v.resize(n);
  scratch.f.resize(n);
  FloatArray u = ArrayOf(scratch.u);
  FloatArray v = ArrayOf(scratch.v);
  FloatArray f = ArrayOf(scratch.f);
  const FloatArray dx = ArrayOf(scratch.dx);
  const FloatArray dy = ArrayOf(scratch.dy);
  const FloatArray dz = ArrayOf(scratch.dz);
  const Eigen::Vector3f euh = (eu / h).cast<float>();
  const Eigen::Vector3f evh = (ev / h).cast<float>();
  const Eigen::Vector3f nf = normal.cast<float>();
  const float u0 = static_cast<float>(shift.dot(eu) / h);
  const float v0 = static_cast<float>(shift.dot(ev) / h);
  const float f0 = static_cast<float>(shift.dot(normal));
  u = dx * euh.x() + dy * euh.y() + dz * euh.z() - u0;
  v = dx * evh.x() + dy * evh.y() + dz * evh.z() - v0;
  f = dx * nf.x() + dy * nf.y() + dz * nf.z() - f0;

  // Moments sum w u^a v^b (a + b <= 4) and sum w f u^a v^b (a + b <= 2).
  const double m_u = (w * u).sum(), m_v = (w * v).sum();
  const double m_uu = (w * u * u).sum(), m_uv = (w * u * v).sum(), m_vv = (w * v * v).sum();

  // One-sided neighbourhood: the origin is far from the weighted (u, v) distribution.
  const Eigen::Vector2d uv_mean = Eigen::Vector2d(m_u, m_v) / total;
  Eigen::Matrix2d uv_cov;
  uv_cov << m_uu, m_uv, m_uv, m_vv;
  uv_cov = uv_cov / total - uv_mean * uv_mean.transpose();
  if (!(uv_cov.determinant() > 0.0)) return plane_result(MlsOutcome::kPlaneFallback);
  const double mahalanobis2 = uv_mean.dot(uv_cov.inverse() * uv_mean);
  if (!(mahalanobis2 <= kOneSidedSigma * kOneSidedSigma)) {
    return plane_result(MlsOutcome::kPlaneFallback);
  }

  const double m_uuu = (w * u * u * u).sum(), m_uuv = (w * u * u * v).sum();
  const double m_uvv = (w * u * v * v).sum(), m_vvv = (w * v * v * v).sum();
  const double m_u4 = (w * u.square() * u.square()).sum();
  const double m_u3v = (w * u.square() * u * v).sum();
  const double m_u2v2 = (w * u.square() * v.square()).sum();
  const double m_uv3 = (w * u * v * v.square()).sum();
  const double m_v4 = (w * v.square() * v.square()).sum();
  Eigen::Matrix<double, 6, 1> rhs;
  rhs << (w * f).sum(), (w * f * u).sum(), (w * f * v).sum(), (w * f * u * u).sum(),
      (w * f * u * v).sum(), (w * f * v * v).sum();

  // Normal equations of g(u, v) = c0 + c1 u + c2 v + c3 u^2 + c4 u v + c5 v^2.
  Eigen::Matrix<double, 6, 6> a;
  a << total, m_u, m_v, m_uu, m_uv, m_vv,       //
      m_u, m_uu, m_uv, m_uuu, m_uuv, m_uvv,     //
      m_v, m_uv, m_vv, m_uuv, m_uvv, m_vvv,     //
      m_uu, m_uuu, m_uuv, m_u4, m_u3v, m_u2v2,  //
      m_uv, m_uuv, m_uvv, m_u3v, m_u2v2, m_uv3, //
      m_vv, m_uvv, m_vvv, m_u2v2, m_uv3, m_v4;
  const Eigen::LDLT<Eigen::Matrix<double, 6, 6>> ldlt(a);
  if (ldlt.info() != Eigen::Success) return plane_result(MlsOutcome::kPlaneFallback);
  const auto pivots = ldlt.vectorD().cwiseAbs();
  if (!(pivots.minCoeff() > kPivotRatio * pivots.maxCoeff())) {
    return plane_result(MlsOutcome::kPlaneFallback);
  }
  const Eigen::Matrix<double, 6, 1> coeff = ldlt.solve(rhs);
  if (!coeff.allFinite()) return plane_result(MlsOutcome::kPlaneFallback);

  // x projected onto the polynomial: x_r + g(0, 0) n; the normal from the gradient of g.
  const double inv_h = 1.0 / h;
  const Eigen::Vector3d position = xr + coeff[0] * normal;
  const Eigen::Vector3d gradient_normal =
      (normal - (coeff[1] * inv_h) * eu - (coeff[2] * inv_h) * ev).normalized();
  if (!position.allFinite() || !gradient_normal.allFinite()) {
    return plane_result(MlsOutcome::kPlaneFallback);
  }
  result.position = position.cast<float>();
  result.normal = orient(gradient_normal).cast<float>();
  result.outcome = converged ? MlsOutcome::kProjected : MlsOutcome::kNotConverged;
  return result;
}

absl::StatusOr<std::vector<MlsProjection>> ProjectAll(const MlsSurface& surface,
                                                      std::span<const Eigen::Vector3f> xs,
                                                      std::span<const Eigen::Vector3f> hints,
                                                      int threads, const Interrupter* interrupter,
                                                      MlsStats* stats) {
  if (!hints.empty() && hints.size() != xs.size()) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "ProjectAll: %d hints for %d points (give none or one per point)", hints.size(),
        xs.size()));
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("mls projection cancelled");
  std::vector<MlsProjection> out(xs.size());
  // Cell by cell, so that the queries of a cell share its candidate block.
  const std::vector<std::uint32_t> order = surface.SpatialOrder(xs);
  std::mutex stats_mutex;
  MlsStats total;
  std::atomic<std::size_t> done{0};
  constexpr std::size_t kGrain = 512;
  const bool ok = ParallelFor(xs.size(), kGrain, threads, interrupter,
                              [&](std::size_t begin, std::size_t end) {
                                MlsStats local;
                                for (std::size_t j = begin; j < end; ++j) {
                                  const std::size_t i = order[j];
                                  std::optional<Eigen::Vector3f> hint;
                                  if (!hints.empty()) hint = hints[i];
                                  out[i] = surface.Project(xs[i], hint);
                                  local.Add(out[i].outcome);
                                }
                                {
                                  std::lock_guard<std::mutex> lock(stats_mutex);
                                  total.Merge(local);
                                }
                                const std::size_t finished = done.fetch_add(end - begin) +
                                                             (end - begin);
                                ReportProgress(interrupter, "mls",
                                               static_cast<double>(finished) /
                                                   static_cast<double>(xs.size()));
                              });
  if (!ok) return absl::CancelledError("mls projection cancelled");
  if (stats != nullptr) stats->Merge(total);
  return out;
}

std::vector<Slot> SlotsNear(const PointSet& points, const HashGrid& grid,
                            const Eigen::AlignedBox3f& box, float margin) {
  std::vector<Slot> slots;
  if (box.isEmpty()) return slots;
  const float m = std::isfinite(margin) ? std::max(margin, 0.0f) : 0.0f;
  const Eigen::AlignedBox3f grown(box.min() - Eigen::Vector3f::Constant(m),
                                  box.max() + Eigen::Vector3f::Constant(m));
  grid.ForEachInBox(points, grown, [&](Slot slot) {
    if (points.is_live(slot)) slots.push_back(slot);
  });
  std::sort(slots.begin(), slots.end());
  return slots;
}

float MlsSupportMargin(const MlsOptions& options, float spacing) {
  if (options.h > 0.0) return static_cast<float>(options.cutoff * options.h);
  const double kth = std::sqrt(static_cast<double>(options.k) / 3.14159265358979323846) *
                     std::max(0.0f, spacing);
  return static_cast<float>(options.cutoff * options.h_scale * kth);
}

}  // namespace scanclean
