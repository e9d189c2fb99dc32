// A signed distance volume over a sparse voxel domain, for automatic hole filling (paper §5.7):
// the narrow band of distances to the MLS surface where samples are, the unknown voxels of the
// holes, their diffusion (Davis et al. 2002, "Filling holes in complex surfaces using volumetric
// diffusion") and the zero set. The domain and its values live in OpenVDB trees inside
// distance_volume.cc; this header is plain data, so nothing that includes it sees OpenVDB.
#ifndef SCANCLEAN_SERVER_VOLUME_DISTANCE_VOLUME_H_
#define SCANCLEAN_SERVER_VOLUME_DISTANCE_VOLUME_H_

#include <Eigen/Core>
#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/options.h"

namespace scanclean {

// Integer voxel coordinates: voxel (i, j, k) is the cube of edge `voxel` centred at
// (i, j, k) * voxel in the local frame of the points (OpenVDB's index space, scaled).
using VoxelCoord = Eigen::Vector3i;

enum class VoxelState : std::uint8_t {
  kUnknown = 0,  // no sample near: the value comes from the diffusion
  kKnown = 1,    // in the narrow band: the signed distance to the MLS surface, held fixed
};

// How the unknown voxels get their values.
enum class DiffusionMethod {
  // The fixed point of the iterated convolution below, solved by conjugate gradients.
  kConjugateGradient,
  // The paper's (Davis et al.'s) iterated convolution itself, sweep after sweep.
  kConvolution,
};

struct DiffusionOptions {
  DiffusionMethod method = DiffusionMethod::kConjugateGradient;
  // Conjugate-gradient iterations or convolution sweeps, at most; in [1, kMaxIterations].
  int max_iterations = 2000;
  // Conjugate gradients stop once the residual is below tolerance times the norm of the right-
  // hand side (the known neighbours' values); the sweeps once no voxel changes by more than
  // tolerance * voxel. In (0, 1).
  double tolerance = 1e-5;

  static constexpr int kMaxIterations = 1000000;
};

// The options of the diffusion, declared once (server/core/options.h) for the tools that run
// it: diffusion (the method: cg or convolution), diffusion_iterations, diffusion_tolerance.
const OptionList<DiffusionOptions>& DiffusionOptionList();

// InvalidArgument naming the field and its bound.
absl::Status Validate(const DiffusionOptions& options);

struct DiffusionReport {
  std::size_t unknown = 0;  // voxels whose value the diffusion set
  int iterations = 0;       // conjugate-gradient iterations or sweeps
  // Conjugate gradients: the final relative residual; sweeps: the largest change of the last
  // sweep (local units).
  double residual = 0.0;
  bool converged = false;  // stopped below the tolerance (not at max_iterations)
};

// The zero set as OpenVDB's mesher (tools::volumeToMesh) extracts it from the domain's values.
struct ZeroSetMesh {
  std::vector<Eigen::Vector3f> vertices;            // local frame
  std::vector<std::array<std::uint32_t, 4>> quads;  // vertex indices
  std::vector<std::array<std::uint32_t, 3>> triangles;
};

// One axis-aligned slice through the volume, for previews (paper Figs. 10-11).
struct VolumeSlice {
  int axis = 2;        // the slice is perpendicular to x (0), y (1) or z (2)
  int index = 0;       // voxel coordinate along `axis`
  VoxelCoord min;      // voxel coordinates of the first pixel (the `axis` entry is `index`)
  int width = 0;       // pixels along the first other axis (y for x slices, else x)
  int height = 0;      // pixels along the second other axis (z for x and y slices, else y)
  float voxel = 0.0f;  // local units per pixel
  // Row-major, width * height: the voxel's value, and its state (0 = not in the domain,
  // 1 = known, 2 = unknown).
  std::vector<float> values;
  std::vector<std::uint8_t> state;
};

// The domain is a union of balls of voxels (AddBall), fixed by Finalize; every domain voxel then
// has an index in [0, size()) in a fixed order (OpenVDB's leaf order, by coordinate), a state
// and a value. Not thread-safe for writes; const methods may run concurrently.
class DistanceVolume {
 public:
  // `voxel`: the edge of a voxel in local units, > 0 and finite.
  explicit DistanceVolume(float voxel);
  ~DistanceVolume();
  DistanceVolume(DistanceVolume&&) noexcept;
  DistanceVolume& operator=(DistanceVolume&&) noexcept;

  float voxel() const;

  // Adds every voxel whose centre lies within `radius` of `center` (local frame) to the domain.
  // Only before Finalize; ResourceExhausted when the trees cannot grow.
  absl::Status AddBall(const Eigen::Vector3f& center, float radius);
  // Voxels in the domain so far (before Finalize: counted as added).
  std::size_t size() const;
  // Fixes the domain and numbers its voxels; every voxel starts unknown with value 0.
  absl::Status Finalize();
  bool finalized() const;

  VoxelCoord coord(std::size_t index) const;
  Eigen::Vector3f center(std::size_t index) const;
  Eigen::Vector3f CenterOf(const VoxelCoord& c) const;
  VoxelCoord CoordOf(const Eigen::Vector3f& x) const;  // the voxel containing x
  // The index of the voxel at `c`, or -1 when it is not in the domain.
  std::int64_t Find(const VoxelCoord& c) const;
  // The six face neighbours of voxel `index` in the domain (-1 for those outside), in the
  // order -x, +x, -y, +y, -z, +z.
  std::array<std::int64_t, 6> Neighbours(std::size_t index) const;

  std::span<const float> values() const;
  std::span<float> mutable_values();
  std::span<const VoxelState> states() const;
  std::span<VoxelState> mutable_states();

  // Extrapolates the known values into the unknown voxels (Davis et al. 2002, as paper §5.7
  // adapts it): iterated convolution with the averaging kernel of a voxel and its face
  // neighbours in the domain, the known voxels held fixed after every sweep. The domain's outer
  // boundary is insulating (a neighbour outside the domain does not count). The sweeps converge
  // to the discrete harmonic extension of the known values: every unknown voxel the mean of its
  // domain neighbours.
  //
  // Deviation, for speed (method kConjugateGradient, the default): that fixed point is solved
  // for directly by conjugate gradients on the same equations. A hole n voxels across needs on
  // the order of n^2 sweeps to settle and a few n conjugate-gradient iterations.
  // kConvolution runs the sweeps themselves.
  //
  // Unknown voxels start at 0. Deterministic: every sweep or iteration reads the previous
  // one's values and sums in a fixed order, so the result does not depend on `threads`
  // (0 = all cores). Cancellation, polled between iterations, yields absl::CancelledError and
  // leaves the values as they were.
  absl::StatusOr<DiffusionReport> Diffuse(const DiffusionOptions& options, int threads = 0,
                                          const Interrupter* interrupter = nullptr);

  // The trilinear value at `x` (local frame) from the eight voxel centres around it, and its
  // gradient (local units per local unit); false when one of them is outside the domain.
  bool Sample(const Eigen::Vector3f& x, float* value, Eigen::Vector3f* gradient = nullptr) const;

  // The zero set of the domain's values, by OpenVDB's mesher. Voxels outside the domain read
  // as `outside_value`, so faces appear where negative domain voxels meet the outside; callers
  // keep only the part they need.
  absl::StatusOr<ZeroSetMesh> ExtractZeroSet(float outside_value) const;

  // A slice perpendicular to `axis` at voxel coordinate `index`, over the domain's bounds.
  VolumeSlice Slice(int axis, int index) const;
  // Voxel coordinate bounds of the domain (inclusive); empty (min > max) for an empty domain.
  std::pair<VoxelCoord, VoxelCoord> Bounds() const;

  // Bytes held now.
  std::size_t MemoryBytes() const;
  // Bytes a finalized domain of `voxels` voxels holds at most while diffusing and meshing.
  static std::size_t EstimateBytes(std::size_t voxels);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_VOLUME_DISTANCE_VOLUME_H_
