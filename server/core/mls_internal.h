// Internals of the MLS projection shared by its sources (server/core/mls*.cc) and by nothing
// else: the constants of the projection and of the scale choice, the per-thread scratch and
// its candidate block, the gather kernels (mls_kernels.cc), the fused weight and polynomial
// passes (mls_passes.cc), the scale field (mls_scales.cc) and MlsSurface::Impl, whose members
// are defined in mls_surface.cc (the samples and their grid), mls_scales.cc (the scale
// choice) and mls_project.cc (the projection).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <utility>
#include <vector>

#include "absl/container/flat_hash_map.h"
#include "server/core/mls.h"
#include "server/core/simd.h"

namespace scanclean {
namespace mls_internal {

// A neighbourhood whose spread (largest covariance entry) is below this fraction of h^2 is
// treated as coincident samples.
constexpr double kCoincidentSpread = 1e-12;
// Middle eigenvalue at most this fraction of the largest: collinear samples, no plane (a strip
// a thousandth as wide as it is long). Not PlaneFit's kCollinearRatio (1e-10): the weighted
// moments here are summed in float lanes, whose rounding (relative ~1e-7) gives exactly
// collinear samples a middle eigenvalue of that order, so the cut must lie well above it.
constexpr double kFloatMomentsCollinearRatio = 1e-6;
// Samples are gathered once within this multiple of the cutoff radius and reused while the
// reference point x_r stays inside the gathered ball.
constexpr float kGatherSlack = 1.15f;
// Aitken steps of the reference-plane iteration: at most this many times the last step.
constexpr double kMaxAitkenFactor = 4.0;
// Surfaces of fewer samples are built on the calling thread (a pass over them takes less than
// starting the workers).
constexpr std::size_t kParallelBuild = std::size_t{1} << 16;
// Planes remembered for the cycle test of the reference-plane iteration.
constexpr int kCycleMemory = 4;
// Polynomial fit: smallest pivot of the (scaled) normal equations relative to the largest
// below which the fit counts as ill-conditioned.
constexpr double kPivotRatio = 1e-7;
// Polynomial fit: the origin of the (u, v) parameterisation lies more than this many weighted
// standard deviations from the weighted mean of the samples: the neighbourhood is one-sided
// and the quadratic would extrapolate.
constexpr double kOneSidedSigma = 2.5;

// The scale chosen from the data (MlsOptions::h_scale = 0; MlsScaleReport, ChooseScales).
// Surfaces of fewer samples take the paper's adaptive h with kFallbackHScale.
constexpr std::size_t kMinScaleSamples = 200;
constexpr double kFallbackHScale = 2.0;
// One probe per kScaleProbeShare samples, at least kMinScaleProbes (or every sample), at most
// kMaxScaleProbes.
constexpr std::size_t kScaleProbeShare = 8;
constexpr std::size_t kMinScaleProbes = 1500;
constexpr std::size_t kMaxScaleProbes = 60000;
// Region cells are sized to hold about this many probes on average (halving or doubling it
// moved the family's ratios by a few per cent either way, no trend).
constexpr double kScaleProbesPerRegion = 64.0;
// The candidate scales: h = kFirstScale * kScaleStep^j * (mean k-neighbour distance), j <
// kScaleLevels; the first kInitialScaleLevels for every probe, the next ones where a region's
// error still falls at the largest so far.
constexpr double kFirstScale = 0.8;
constexpr double kScaleStep = 1.4142135623730951;
constexpr int kScaleLevels = 8;
constexpr int kInitialScaleLevels = 3;
// Probe projections: converged at moves below kProbeTolerance h (the divergence is a
// difference of two of them); the divergence by a move of kDivergenceStep h along the normal
// (0.1 and 0.4 chose alike); a region's mean divergence counts at most kMaxDivergence.
constexpr double kProbeTolerance = 1e-5;
constexpr double kDivergenceStep = 0.2;
constexpr double kMaxDivergence = 0.99;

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
  // Per row of cells (dz, dy in -1..1, row 3 (dz + 1) + dy + 1): the first occupied cell
  // (in key order) at or after the row's first block cell, where the next block's search
  // for the row starts when the next query is in a later cell of the same row.
  std::uint32_t row_cursor[9] = {};
};

// The squared length of (dx, dy, dz), in one fixed evaluation order for every gather path.
inline float Dist2(float dx, float dy, float dz) { return dx * dx + dy * dy + dz * dz; }

// An allocator whose value-less construct leaves the element uninitialised, so that growing a
// scratch buffer before filling it does not first zero it.
template <typename T>
struct UninitializedAllocator : std::allocator<T> {
  template <typename U>
  struct rebind {
    using other = UninitializedAllocator<U>;
  };
  UninitializedAllocator() = default;
  template <typename U>
  UninitializedAllocator(const UninitializedAllocator<U>&) noexcept {}
  template <typename U>
  void construct(U* p) noexcept {
    ::new (static_cast<void*>(p)) U;
  }
  template <typename U, typename... Args>
  void construct(U* p, Args&&... args) {
    ::new (static_cast<void*>(p)) U(std::forward<Args>(args)...);
  }
};
template <typename T>
using Buffer = std::vector<T, UninitializedAllocator<T>>;

// Room past the gathered samples for the widest pass's lanes.
constexpr std::size_t kLanes = 16;
// The gathered samples are padded to a multiple of the active passes' lanes (PassLanes()).
std::size_t PassLanes();

// Per-thread scratch of Project, so that a projection allocates nothing once warm.
// The gathered support is kept as structure-of-arrays offsets from the gather centre, padded
// to a multiple of kLanes with far-off offsets (outside every cutoff ball the passes use), so
// that the fused weight and moment passes run over whole vectors.
struct Scratch {
  Buffer<std::uint32_t> index;  // sample indices of the current gather (unpadded)
  Buffer<float> gx, gy, gz;     // their offsets from the gather centre (padded)
  Buffer<float> w;              // the weights of the last pass (padded; pads 0)
  Buffer<float> knn;            // candidate squared distances of the adaptive h
  Block block;

  std::size_t size() const { return index.size(); }
  std::size_t padded() const { return gx.size(); }
  void Clear() {
    index.clear();
    gx.clear();
    gy.clear();
    gz.clear();
  }
  // Pads the offsets with `far` (componentwise) up to a multiple of PassLanes().
  void Pad(float far) {
    const std::size_t n = index.size();
    const std::size_t lanes = PassLanes();
    const std::size_t m = (n + lanes - 1) / lanes * lanes;
    gx.resize(n);
    gy.resize(n);
    gz.resize(n);
    gx.resize(m, far);
    gy.resize(m, far);
    gz.resize(m, far);
  }
};

// Eight lanes (AVX2 and FMA), sixteen (AVX-512) for the weight and polynomial passes:
// decided once per process (mls_kernels.cc).
extern const bool kWideLanes;
extern const bool kWidestLanes;

// The candidate-block filters and gather kernels (mls_kernels.cc, where each is described).
std::size_t FilterBlockScalar(const Block& block, std::size_t n, const Eigen::Vector3f& c, float r2,
                              const float* d2, std::uint32_t* out_index, float* out_x, float* out_y,
                              float* out_z);
#if defined(__x86_64__)
[[SCANCLEAN_TARGET_AVX2]] std::size_t FilterBlock8(const Block& block, std::size_t n,
                                                   const Eigen::Vector3f& c, float r2,
                                                   const float* d2, std::uint32_t* out_index,
                                                   float* out_x, float* out_y, float* out_z);

// AVX-512 kernels whose distances must have Dist2's bits: mls_kernels.cc is built with
// -ffp-contract=off, so the separate multiplies and adds are not fused.
[[SCANCLEAN_TARGET_AVX512]] std::size_t FilterBlock16(const Block& block, std::size_t n,
                                                      const Eigen::Vector3f& c, float r2,
                                                      const float* d2, std::uint32_t* out_index,
                                                      float* out_x, float* out_y, float* out_z);
[[SCANCLEAN_TARGET_AVX512]] std::size_t TakeRange16(const float* xs, const float* ys,
                                                    const float* zs, std::uint32_t begin,
                                                    std::uint32_t end, const Eigen::Vector3f& c,
                                                    float r2, std::size_t kept,
                                                    std::uint32_t* out_index, float* out_x,
                                                    float* out_y, float* out_z);
[[SCANCLEAN_TARGET_AVX2]] std::size_t DistancePass8(const Block& block, std::size_t n,
                                                    const Eigen::Vector3f& x, float r2, float* d2,
                                                    float* near);
// The most candidates SmallestSorted8 ranks.
constexpr std::size_t kRankMax = 64;
[[SCANCLEAN_TARGET_AVX2]] void SmallestSorted8(const float* d, std::size_t n, std::size_t m,
                                               float* out);
#endif

// The calling thread's scratch (mls_kernels.cc).
Scratch& ThreadScratch();

// The weighted moments of one reference-plane pass: sums of w, w d and w d d^T over the
// gathered samples, d the offset from x_r.
struct PlaneMoments {
  float w = 0.0f;
  float x = 0.0f, y = 0.0f, z = 0.0f;
  float xx = 0.0f, xy = 0.0f, xz = 0.0f, yy = 0.0f, yz = 0.0f, zz = 0.0f;
  int samples = 0;  // within the cutoff
};

// The fused passes (mls_passes.cc, where each is described).
PlaneMoments WeighPass(const Eigen::Vector3f& o, float cutoff2, float neg_inv_h2, Scratch* scratch);
template <bool kSpread>
void PolynomialPass(const Eigen::Vector3f& o, const Eigen::Vector3f& euh,
                    const Eigen::Vector3f& evh, const Eigen::Vector3f& nf, float u0, float v0,
                    float f0, const Scratch& scratch, double uv[15], double fuv[6],
                    double spread[2]);

}  // namespace mls_internal

// The h chosen from the data: per region cell, log h, blended between the regions around a
// point with Gaussian weights of the distance to their probes' centroid (so that h varies
// smoothly over the surface).
struct ScaleField {
  float cell = 0.0f;
  Eigen::Vector3f origin = Eigen::Vector3f::Zero();
  absl::flat_hash_map<std::uint64_t, std::uint32_t> region_of;  // cell key -> region
  std::vector<Eigen::Vector3f> centre;                          // per region
  std::vector<float> log_h;                                     // per region
  float fallback_log_h = 0.0f;  // the median, where no region is near

  bool empty() const { return log_h.empty(); }
  static std::uint64_t Key(std::int64_t ix, std::int64_t iy, std::int64_t iz) {
    constexpr std::int64_t kBias = std::int64_t{1} << 20;
    constexpr std::uint64_t kMask = (std::uint64_t{1} << 21) - 1;
    return (static_cast<std::uint64_t>(ix + kBias) & kMask) |
           ((static_cast<std::uint64_t>(iy + kBias) & kMask) << 21) |
           ((static_cast<std::uint64_t>(iz + kBias) & kMask) << 42);
  }
  std::array<std::int64_t, 3> CellOf(const Eigen::Vector3f& x) const {
    std::array<std::int64_t, 3> c;
    for (int a = 0; a < 3; ++a) {
      const float v = std::floor((x[a] - origin[a]) / cell);
      c[a] = static_cast<std::int64_t>(std::clamp(v, -1e6f, 1e6f));
    }
    return c;
  }
  // h at x (scan units).
  double At(const Eigen::Vector3f& x) const {
    const std::array<std::int64_t, 3> c = CellOf(x);
    const float inv_width2 = 1.0f / (0.36f * cell * cell);  // Gaussian of width 0.6 cells
    double sum_w = 0.0, sum = 0.0;
    for (int dz = -1; dz <= 1; ++dz) {
      for (int dy = -1; dy <= 1; ++dy) {
        for (int dx = -1; dx <= 1; ++dx) {
          const auto it = region_of.find(Key(c[0] + dx, c[1] + dy, c[2] + dz));
          if (it == region_of.end()) continue;
          const double w = std::exp(-(x - centre[it->second]).squaredNorm() * inv_width2);
          sum_w += w;
          sum += w * log_h[it->second];
        }
      }
    }
    return std::exp(sum_w > 1e-30 ? sum / sum_w : fallback_log_h);
  }
};

// A probe projection of the scale choice: its h and tolerance, and optionally one sample
// (an index into the surface's positions) moved to `sample_at`.
struct ProbeControl {
  double h = 0.0;
  double tolerance = 0.0;
  std::int64_t sample = -1;
  Eigen::Vector3f sample_at = Eigen::Vector3f::Zero();
};

// What a probe projection reports: the height of x above the fitted surface along the
// reference plane's normal, and the noise variance estimate of the degree-2 fit (residual over
// effective degrees of freedom; < 0: none).
struct ProbeFit {
  double residual = 0.0;
  double noise2 = -1.0;
};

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
  std::vector<std::uint64_t> cell_keys;  // key of each cell, ascending
  // Cells of the bounds per axis, and whether their dense index (x fastest, then y, then z,
  // the order of the keys) fits 32 bits.
  std::int64_t dims[3] = {1, 1, 1};
  bool dense_cells = false;
  std::vector<std::uint32_t> cell_begin;
  // The positions again as structure of arrays (the candidate blocks copy from them).
  std::vector<float> xs, ys, zs;

  std::uint64_t KeyOf(std::int64_t ix, std::int64_t iy, std::int64_t iz) const {
    return static_cast<std::uint64_t>(ix) | (static_cast<std::uint64_t>(iy) << kKeyBits) |
           (static_cast<std::uint64_t>(iz) << (2 * kKeyBits));
  }
  // The cell's dense index (valid when dense_cells).
  std::uint64_t DenseIndex(std::int64_t ix, std::int64_t iy, std::int64_t iz) const {
    return static_cast<std::uint64_t>(ix + dims[0] * (iy + dims[1] * iz));
  }
  std::int64_t CellCoord(float value, int axis) const {
    const float c = std::floor((value - grid_origin[axis]) * inv_cell_size);
    if (!(c > 0.0f)) return 0;
    return c >= static_cast<float>(kMaxCoord) ? kMaxCoord : static_cast<std::int64_t>(c);
  }
  void BuildGrid(float cell, int threads);
  // The samples within `radius` of `center`, in a fixed order, into the scratch buffers.
  void Gather(const Eigen::Vector3f& center, float radius, mls_internal::Scratch* scratch) const;
  // The candidate block of x's cell into scratch->block (kept when it is already there);
  // returns the radius of the ball around x whose samples are all in the block (<= 0: none).
  float BlockFor(const Eigen::Vector3f& x, mls_internal::Scratch* scratch) const;
  // The mean distance from x to its min(k, samples) nearest samples (0 without samples), from
  // the block when its guaranteed ball holds k of them, else from widening gathers. With
  // `kth`, the distance of the k-th (or farthest) of them.
  // With `prefiltered`, scratch->knn already holds the block's squared distances within
  // knn_reach (knn_reach < covered), in block order.
  double MeanKnnDistance(const Eigen::Vector3f& x, float covered, mls_internal::Scratch* scratch,
                         float* kth = nullptr, bool prefiltered = false) const;
  MlsProjection Project(const Eigen::Vector3f& x,
                        const std::optional<Eigen::Vector3f>& hint) const {
    return ProjectWith(x, hint, nullptr, nullptr);
  }
  // Project, or with `probe` a probe projection (its h and tolerance, one sample moved); with
  // `fit`, what the scale choice needs of the fit at x.
  MlsProjection ProjectWith(const Eigen::Vector3f& x, const std::optional<Eigen::Vector3f>& hint,
                            const ProbeControl* probe, ProbeFit* fit) const;
  // Whether h comes from the data, and the field holds it.
  bool FieldScale() const {
    return !(options.h > 0.0) && !(options.h_scale > 0.0) && !field.empty();
  }
  // The mean distance from x to its k nearest samples (0 without samples).
  double SpacingAt(const Eigen::Vector3f& x, mls_internal::Scratch* scratch) const;
  // Chooses the scale field from the data (MlsScaleReport); leaves it empty for surfaces of
  // fewer than kMinScaleSamples samples.
  void ChooseScales(int threads);

  ScaleField field;
  MlsScaleReport scale_report;

  static constexpr int kKeyBits = 21;
  static constexpr std::int64_t kMaxCoord = (std::int64_t{1} << kKeyBits) - 1;
};

}  // namespace scanclean
