#include "server/volume/distance_volume.h"

#include <openvdb/openvdb.h>
#include <openvdb/tools/VolumeToMesh.h>
#include <openvdb/tree/ValueAccessor.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/core/parallel.h"
#include "server/volume/openvdb_util.h"

namespace scanclean {
namespace {

using volume_internal::Guarded;
using volume_internal::InitializeOpenVdb;

constexpr int kNoIndex = -1;
// Unknown voxels per block of a parallel sweep (fixed blocks: sums independent of threads).
constexpr std::size_t kSweepGrain = 4096;
// Face neighbour offsets, in the order of DistanceVolume::Neighbours.
constexpr int kOffsets[6][3] = {{-1, 0, 0}, {1, 0, 0},  {0, -1, 0},
                                {0, 1, 0},  {0, 0, -1}, {0, 0, 1}};

openvdb::Coord ToCoord(const VoxelCoord& c) { return openvdb::Coord(c.x(), c.y(), c.z()); }
VoxelCoord FromCoord(const openvdb::Coord& c) { return VoxelCoord(c.x(), c.y(), c.z()); }

// Face neighbours of every voxel of `coords` through `index` (coordinate -> index).
std::vector<std::array<std::int32_t, 6>> NeighbourTable(const std::vector<VoxelCoord>& coords,
                                                        const openvdb::Int32Grid& index) {
  std::vector<std::array<std::int32_t, 6>> out(coords.size());
  openvdb::Int32Grid::ConstAccessor acc = index.getConstAccessor();
  for (std::size_t i = 0; i < coords.size(); ++i) {
    const VoxelCoord& c = coords[i];
    for (int d = 0; d < 6; ++d) {
      const openvdb::Coord n(c.x() + kOffsets[d][0], c.y() + kOffsets[d][1],
                             c.z() + kOffsets[d][2]);
      std::int32_t v = kNoIndex;
      out[i][d] = acc.probeValue(n, v) ? v : kNoIndex;
    }
  }
  return out;
}

// The diffusion problem over the unknown voxels: for every unknown voxel k (voxel unknown[k])
// its domain degree and, per face neighbour, the unknown index (or -1) and the known values'
// sum. Row k of the system: degree_k x_k - sum of unknown neighbours' x = known_sum_k.
struct Problem {
  std::vector<std::int32_t> unknown;
  std::vector<std::array<std::int32_t, 6>> links;  // unknown indices of the neighbours, or -1
  std::vector<double> degree;
  std::vector<double> known_sum;
};

Problem MakeProblem(const std::vector<std::array<std::int32_t, 6>>& neighbours,
                    const std::vector<VoxelState>& states, const std::vector<float>& values) {
  Problem p;
  std::vector<std::int32_t> position(states.size(), kNoIndex);
  for (std::size_t i = 0; i < states.size(); ++i) {
    if (states[i] == VoxelState::kUnknown) {
      position[i] = static_cast<std::int32_t>(p.unknown.size());
      p.unknown.push_back(static_cast<std::int32_t>(i));
    }
  }
  const std::size_t m = p.unknown.size();
  p.links.resize(m);
  p.degree.assign(m, 0.0);
  p.known_sum.assign(m, 0.0);
  for (std::size_t k = 0; k < m; ++k) {
    for (int d = 0; d < 6; ++d) {
      const std::int32_t j = neighbours[p.unknown[k]][d];
      p.links[k][d] = kNoIndex;
      if (j == kNoIndex) continue;
      p.degree[k] += 1.0;
      if (states[j] == VoxelState::kKnown) {
        p.known_sum[k] += values[j];
      } else {
        p.links[k][d] = position[j];
      }
    }
  }
  return p;
}

// Fixed blocks of [0, n), so that per-block sums, added in block order, do not depend on the
// number of threads.
std::size_t BlockCount(std::size_t n) { return (n + kSweepGrain - 1) / kSweepGrain; }

// Runs fn(begin, end, block) over the fixed blocks; false when cancelled.
template <typename Fn>
bool ForBlocks(std::size_t n, int threads, const Interrupter* interrupter, Fn&& fn) {
  return ParallelFor(BlockCount(n), 1, threads, interrupter, [&](std::size_t b0, std::size_t b1) {
    for (std::size_t b = b0; b < b1; ++b) {
      fn(b * kSweepGrain, std::min(n, (b + 1) * kSweepGrain), b);
    }
  });
}

// The paper's diffusion: sweeps of the averaging kernel (a voxel and its face neighbours in
// the domain), known voxels fixed, until no voxel changes by more than `tolerance`.
bool Convolve(const Problem& p, double tolerance, int max_sweeps, int threads,
              const Interrupter* interrupter, std::vector<double>* x, int* sweeps,
              double* last_change) {
  const std::size_t m = p.unknown.size();
  std::vector<double> next(m);
  std::vector<double> block_change(BlockCount(m));
  for (int sweep = 0; sweep < max_sweeps; ++sweep) {
    if (WasCancelled(interrupter)) return false;
    const std::vector<double>& cur = *x;
    if (!ForBlocks(m, threads, interrupter,
                   [&](std::size_t begin, std::size_t end, std::size_t block) {
                     double change = 0.0;
                     for (std::size_t k = begin; k < end; ++k) {
                       double sum = cur[k] + p.known_sum[k];
                       for (std::int32_t j : p.links[k]) {
                         if (j != kNoIndex) sum += cur[j];
                       }
                       next[k] = sum / (1.0 + p.degree[k]);
                       change = std::max(change, std::abs(next[k] - cur[k]));
                     }
                     block_change[block] = change;
                   })) {
      return false;
    }
    x->swap(next);
    *sweeps = sweep + 1;
    *last_change = *std::max_element(block_change.begin(), block_change.end());
    if (*last_change <= tolerance) break;
  }
  return true;
}

// The fixed point of the same sweeps, degree_k x_k - sum x_neighbours = known_sum_k, by
// conjugate gradients preconditioned with the degrees (the matrix is the graph Laplacian of the
// unknown voxels with the known ones as boundary values: symmetric, positive semi-definite, and
// definite on every group of unknown voxels that touches a known one). Stops when the residual
// falls below tolerance times the right-hand side's norm.
bool SolveFixedPoint(const Problem& p, double tolerance, int max_iterations, int threads,
                     const Interrupter* interrupter, std::vector<double>* x, int* iterations,
                     double* relative_residual) {
  const std::size_t m = p.unknown.size();
  std::vector<double> r(m), z(m), d(m), q(m);
  std::vector<double> partial(BlockCount(m));
  auto multiply = [&](const std::vector<double>& v, std::vector<double>* out) {
    return ForBlocks(m, threads, interrupter, [&](std::size_t begin, std::size_t end, std::size_t) {
      for (std::size_t k = begin; k < end; ++k) {
        double s = p.degree[k] * v[k];
        for (std::int32_t j : p.links[k]) {
          if (j != kNoIndex) s -= v[j];
        }
        (*out)[k] = s;
      }
    });
  };
  auto dot = [&](const std::vector<double>& a, const std::vector<double>& b, double* out) {
    if (!ForBlocks(m, threads, interrupter,
                   [&](std::size_t begin, std::size_t end, std::size_t block) {
                     double s = 0.0;
                     for (std::size_t k = begin; k < end; ++k) s += a[k] * b[k];
                     partial[block] = s;
                   })) {
      return false;
    }
    *out = 0.0;
    for (double v : partial) *out += v;  // block order: independent of the thread count
    return true;
  };
  double bnorm2 = 0.0;
  if (!dot(p.known_sum, p.known_sum, &bnorm2)) return false;
  if (!multiply(*x, &q)) return false;
  for (std::size_t k = 0; k < m; ++k) r[k] = p.known_sum[k] - q[k];
  auto precondition = [&] {
    for (std::size_t k = 0; k < m; ++k) z[k] = p.degree[k] > 0.0 ? r[k] / p.degree[k] : 0.0;
  };
  precondition();
  d = z;
  double rz = 0.0, rr = 0.0;
  if (!dot(r, z, &rz) || !dot(r, r, &rr)) return false;
  const double goal = tolerance * tolerance * std::max(bnorm2, 1e-300);
  *iterations = 0;
  while (rr > goal && *iterations < max_iterations) {
    if (WasCancelled(interrupter)) return false;
    double dq = 0.0;
    if (!multiply(d, &q) || !dot(d, q, &dq)) return false;
    if (!(dq > 0.0)) break;  // nothing left to reduce (a group without known voxels)
    const double alpha = rz / dq;
    for (std::size_t k = 0; k < m; ++k) {
      (*x)[k] += alpha * d[k];
      r[k] -= alpha * q[k];
    }
    precondition();
    double rz_next = 0.0;
    if (!dot(r, z, &rz_next) || !dot(r, r, &rr)) return false;
    const double beta = rz_next / rz;
    rz = rz_next;
    for (std::size_t k = 0; k < m; ++k) d[k] = z[k] + beta * d[k];
    ++*iterations;
  }
  *relative_residual = bnorm2 > 0.0 ? std::sqrt(rr / bnorm2) : 0.0;
  return true;
}

}  // namespace

namespace {

constexpr OptionChoice<DiffusionMethod> kDiffusionMethods[] = {
    {"cg", DiffusionMethod::kConjugateGradient},
    {"convolution", DiffusionMethod::kConvolution},
};

}  // namespace

const OptionList<DiffusionOptions>& DiffusionOptionList() {
  using O = DiffusionOptions;
  static const auto* const list = new OptionList<O>(
      OptionList<O>()
          .Choice("diffusion", &O::method, kDiffusionMethods,
                  "how the holes' voxels get their values: cg (the fixed point of the iterated "
                  "convolution, by conjugate gradients) or convolution (the sweeps themselves)")
          .Int("diffusion_iterations", &O::max_iterations,
               OptionRange::Closed(1, O::kMaxIterations),
               "conjugate-gradient iterations or convolution sweeps, at most")
          .Real("diffusion_tolerance", &O::tolerance, OptionRange::Open(0, 1),
                "stop below this relative residual (cg) or change per sweep in voxels "
                "(convolution)"));
  return *list;
}

absl::Status Validate(const DiffusionOptions& options) {
  return DiffusionOptionList().Validate(options);
}

struct DistanceVolume::Impl {
  float voxel = 1.0f;
  bool finalized = false;
  openvdb::Int32Grid::Ptr index;  // coordinate -> voxel index (0 while building)
  std::vector<VoxelCoord> coords;
  std::vector<float> values;
  std::vector<VoxelState> states;
  std::vector<std::array<std::int32_t, 6>> neighbours;
};

DistanceVolume::DistanceVolume(float voxel) : impl_(std::make_unique<Impl>()) {
  InitializeOpenVdb();
  impl_->voxel = voxel > 0.0f && std::isfinite(voxel) ? voxel : 1.0f;
  impl_->index = openvdb::Int32Grid::create(kNoIndex);
}
DistanceVolume::~DistanceVolume() = default;
DistanceVolume::DistanceVolume(DistanceVolume&&) noexcept = default;
DistanceVolume& DistanceVolume::operator=(DistanceVolume&&) noexcept = default;

float DistanceVolume::voxel() const { return impl_->voxel; }

absl::Status DistanceVolume::AddBall(const Eigen::Vector3f& center, float radius) {
  if (impl_->finalized) return absl::FailedPreconditionError("AddBall after Finalize");
  if (!center.allFinite() || !(radius >= 0.0f) || !std::isfinite(radius)) {
    return absl::InvalidArgumentError("AddBall: the centre and radius must be finite");
  }
  return Guarded("distance volume", [&]() -> absl::Status {
    const float v = impl_->voxel;
    const VoxelCoord lo = CoordOf(center - Eigen::Vector3f::Constant(radius));
    const VoxelCoord hi = CoordOf(center + Eigen::Vector3f::Constant(radius));
    const double r2 = static_cast<double>(radius) * radius;
    openvdb::Int32Grid::Accessor acc = impl_->index->getAccessor();
    for (int x = lo.x(); x <= hi.x(); ++x) {
      const double dx = x * static_cast<double>(v) - center.x();
      for (int y = lo.y(); y <= hi.y(); ++y) {
        const double dy = y * static_cast<double>(v) - center.y();
        for (int z = lo.z(); z <= hi.z(); ++z) {
          const double dz = z * static_cast<double>(v) - center.z();
          if (dx * dx + dy * dy + dz * dz <= r2) acc.setValueOn(openvdb::Coord(x, y, z), 0);
        }
      }
    }
    return absl::OkStatus();
  });
}

std::size_t DistanceVolume::size() const {
  return impl_->finalized ? impl_->coords.size()
                          : static_cast<std::size_t>(impl_->index->activeVoxelCount());
}

absl::Status DistanceVolume::Finalize() {
  if (impl_->finalized) return absl::OkStatus();
  return Guarded("distance volume", [&]() -> absl::Status {
    Impl& m = *impl_;
    m.coords.clear();
    m.coords.reserve(static_cast<std::size_t>(m.index->activeVoxelCount()));
    // Leaves in tree order, voxels in offset order: a fixed order for a given domain.
    for (auto leaf = m.index->tree().beginLeaf(); leaf; ++leaf) {
      for (auto it = leaf->beginValueOn(); it; ++it) {
        it.setValue(static_cast<std::int32_t>(m.coords.size()));
        m.coords.push_back(FromCoord(it.getCoord()));
      }
    }
    m.values.assign(m.coords.size(), 0.0f);
    m.states.assign(m.coords.size(), VoxelState::kUnknown);
    m.neighbours = NeighbourTable(m.coords, *m.index);
    m.finalized = true;
    return absl::OkStatus();
  });
}

bool DistanceVolume::finalized() const { return impl_->finalized; }

VoxelCoord DistanceVolume::coord(std::size_t index) const { return impl_->coords[index]; }

Eigen::Vector3f DistanceVolume::center(std::size_t index) const {
  return CenterOf(impl_->coords[index]);
}

Eigen::Vector3f DistanceVolume::CenterOf(const VoxelCoord& c) const {
  return c.cast<float>() * impl_->voxel;
}

VoxelCoord DistanceVolume::CoordOf(const Eigen::Vector3f& x) const {
  const Eigen::Vector3f f = x / impl_->voxel;
  return VoxelCoord(static_cast<int>(std::floor(f.x() + 0.5f)),
                    static_cast<int>(std::floor(f.y() + 0.5f)),
                    static_cast<int>(std::floor(f.z() + 0.5f)));
}

std::int64_t DistanceVolume::Find(const VoxelCoord& c) const {
  if (!impl_->finalized) return kNoIndex;
  std::int32_t v = kNoIndex;
  return impl_->index->tree().probeValue(ToCoord(c), v) ? v : kNoIndex;
}

std::array<std::int64_t, 6> DistanceVolume::Neighbours(std::size_t index) const {
  std::array<std::int64_t, 6> out;
  for (int d = 0; d < 6; ++d) out[d] = impl_->neighbours[index][d];
  return out;
}

std::span<const float> DistanceVolume::values() const { return impl_->values; }
std::span<float> DistanceVolume::mutable_values() { return impl_->values; }
std::span<const VoxelState> DistanceVolume::states() const { return impl_->states; }
std::span<VoxelState> DistanceVolume::mutable_states() { return impl_->states; }

absl::StatusOr<DiffusionReport> DistanceVolume::Diffuse(const DiffusionOptions& options,
                                                        int threads,
                                                        const Interrupter* interrupter) {
  if (absl::Status s = Validate(options); !s.ok()) return s;
  if (!impl_->finalized) return absl::FailedPreconditionError("Diffuse before Finalize");
  if (WasCancelled(interrupter)) return absl::CancelledError("diffusion cancelled");
  DiffusionReport report;
  absl::Status status = Guarded("diffusion", [&]() -> absl::Status {
    Impl& m = *impl_;
    const Problem p = MakeProblem(m.neighbours, m.states, m.values);
    report.unknown = p.unknown.size();
    std::vector<double> x(p.unknown.size(), 0.0);
    bool done = true;
    if (options.method == DiffusionMethod::kConvolution) {
      done = Convolve(p, options.tolerance * m.voxel, options.max_iterations, threads, interrupter,
                      &x, &report.iterations, &report.residual);
      report.converged = report.residual <= options.tolerance * m.voxel;
    } else {
      done = SolveFixedPoint(p, options.tolerance, options.max_iterations, threads, interrupter, &x,
                             &report.iterations, &report.residual);
      report.converged = report.residual <= options.tolerance;
    }
    if (!done) return absl::CancelledError("diffusion cancelled");
    for (std::size_t k = 0; k < p.unknown.size(); ++k) {
      m.values[p.unknown[k]] = static_cast<float>(x[k]);
    }
    ReportProgress(interrupter, "diffuse", 1.0);
    return absl::OkStatus();
  });
  if (!status.ok()) return status;
  return report;
}

bool DistanceVolume::Sample(const Eigen::Vector3f& x, float* value,
                            Eigen::Vector3f* gradient) const {
  if (!impl_->finalized || !x.allFinite()) return false;
  const float v = impl_->voxel;
  const Eigen::Vector3f f = x / v;
  const Eigen::Vector3f base(std::floor(f.x()), std::floor(f.y()), std::floor(f.z()));
  const Eigen::Vector3f t = f - base;
  const VoxelCoord b = base.cast<int>();
  openvdb::Int32Grid::ConstAccessor acc = impl_->index->getConstAccessor();
  float corner[2][2][2];
  for (int dx = 0; dx < 2; ++dx) {
    for (int dy = 0; dy < 2; ++dy) {
      for (int dz = 0; dz < 2; ++dz) {
        std::int32_t i = kNoIndex;
        if (!acc.probeValue(openvdb::Coord(b.x() + dx, b.y() + dy, b.z() + dz), i)) return false;
        corner[dx][dy][dz] = impl_->values[i];
      }
    }
  }
  auto lerp = [](float a, float c, float s) { return a + s * (c - a); };
  // Along z, then y, then x.
  float cz[2][2];
  for (int dx = 0; dx < 2; ++dx) {
    for (int dy = 0; dy < 2; ++dy) cz[dx][dy] = lerp(corner[dx][dy][0], corner[dx][dy][1], t.z());
  }
  const float c0 = lerp(cz[0][0], cz[0][1], t.y());
  const float c1 = lerp(cz[1][0], cz[1][1], t.y());
  *value = lerp(c0, c1, t.x());
  if (gradient != nullptr) {
    const float gx = c1 - c0;
    const float gy = lerp(cz[0][1] - cz[0][0], cz[1][1] - cz[1][0], t.x());
    float dz0[2][2];
    for (int dx = 0; dx < 2; ++dx) {
      for (int dy = 0; dy < 2; ++dy) dz0[dx][dy] = corner[dx][dy][1] - corner[dx][dy][0];
    }
    const float gz =
        lerp(lerp(dz0[0][0], dz0[0][1], t.y()), lerp(dz0[1][0], dz0[1][1], t.y()), t.x());
    *gradient = Eigen::Vector3f(gx, gy, gz) / v;
  }
  return true;
}

absl::StatusOr<ZeroSetMesh> DistanceVolume::ExtractZeroSet(float outside_value) const {
  if (!impl_->finalized) return absl::FailedPreconditionError("ExtractZeroSet before Finalize");
  ZeroSetMesh mesh;
  absl::Status status = Guarded("zero set", [&]() -> absl::Status {
    openvdb::FloatGrid::Ptr grid = openvdb::FloatGrid::create(outside_value);
    grid->setTransform(openvdb::math::Transform::createLinearTransform(impl_->voxel));
    openvdb::FloatGrid::Accessor acc = grid->getAccessor();
    for (std::size_t i = 0; i < impl_->coords.size(); ++i) {
      acc.setValueOn(ToCoord(impl_->coords[i]), impl_->values[i]);
    }
    std::vector<openvdb::Vec3s> points;
    std::vector<openvdb::Vec3I> triangles;
    std::vector<openvdb::Vec4I> quads;
    openvdb::tools::volumeToMesh(*grid, points, triangles, quads, /*isovalue=*/0.0,
                                 /*adaptivity=*/0.0);
    mesh.vertices.reserve(points.size());
    for (const openvdb::Vec3s& p : points) mesh.vertices.emplace_back(p.x(), p.y(), p.z());
    for (const openvdb::Vec4I& q : quads) mesh.quads.push_back({q[0], q[1], q[2], q[3]});
    for (const openvdb::Vec3I& t : triangles) mesh.triangles.push_back({t[0], t[1], t[2]});
    return absl::OkStatus();
  });
  if (!status.ok()) return status;
  return mesh;
}

std::pair<VoxelCoord, VoxelCoord> DistanceVolume::Bounds() const {
  VoxelCoord lo = VoxelCoord::Constant(std::numeric_limits<int>::max());
  VoxelCoord hi = VoxelCoord::Constant(std::numeric_limits<int>::min());
  if (impl_->finalized) {
    for (const VoxelCoord& c : impl_->coords) {
      lo = lo.cwiseMin(c);
      hi = hi.cwiseMax(c);
    }
  } else {
    const openvdb::CoordBBox box = impl_->index->evalActiveVoxelBoundingBox();
    if (!box.empty()) {
      lo = FromCoord(box.min());
      hi = FromCoord(box.max());
    }
  }
  return {lo, hi};
}

VolumeSlice DistanceVolume::Slice(int axis, int index) const {
  VolumeSlice slice;
  slice.axis = std::clamp(axis, 0, 2);
  slice.index = index;
  slice.voxel = impl_->voxel;
  const auto [lo, hi] = Bounds();
  if ((lo.array() > hi.array()).any()) return slice;
  const int a = slice.axis == 0 ? 1 : 0;  // pixel x
  const int b = slice.axis == 2 ? 1 : 2;  // pixel y
  slice.min = lo;
  slice.min[slice.axis] = index;
  slice.width = hi[a] - lo[a] + 1;
  slice.height = hi[b] - lo[b] + 1;
  slice.values.assign(static_cast<std::size_t>(slice.width) * slice.height, 0.0f);
  slice.state.assign(slice.values.size(), 0);
  for (int y = 0; y < slice.height; ++y) {
    for (int x = 0; x < slice.width; ++x) {
      VoxelCoord c = slice.min;
      c[a] += x;
      c[b] += y;
      const std::int64_t i = Find(c);
      if (i < 0) continue;
      const std::size_t at = static_cast<std::size_t>(y) * slice.width + x;
      slice.values[at] = impl_->values[i];
      slice.state[at] = impl_->states[i] == VoxelState::kKnown ? 1 : 2;
    }
  }
  return slice;
}

std::size_t DistanceVolume::MemoryBytes() const {
  const Impl& m = *impl_;
  return static_cast<std::size_t>(m.index->memUsage()) + m.coords.capacity() * sizeof(VoxelCoord) +
         m.values.capacity() * sizeof(float) + m.states.capacity() * sizeof(VoxelState) +
         m.neighbours.capacity() * sizeof(m.neighbours[0]);
}

std::size_t DistanceVolume::EstimateBytes(std::size_t voxels) {
  // Per voxel: coordinate 12, value 4, state 1, neighbours 24, index tree ~8 (leaves of 8^3
  // int32, part-filled at the domain's surface); the diffusion's problem (links 24, degree and
  // known sum 16, index 4) and four double vectors of conjugate gradients (32); the mesher's
  // float tree of the domain (~8) and the transient per-unknown position table (4).
  constexpr std::size_t kPerVoxel = 49 + 76 + 12;
  return voxels * kPerVoxel + (std::size_t{1} << 16);
}

}  // namespace scanclean
