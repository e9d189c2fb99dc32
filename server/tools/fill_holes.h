// Automatic hole filling by volumetric diffusion (paper §5.7): Davis et al.'s diffusion of a
// signed distance field (2002), with the field taken from the MLS surface of the points, over
// sparse voxel grids around the holes; returns only new points.
#ifndef SCANCLEAN_SERVER_TOOLS_FILL_HOLES_H_
#define SCANCLEAN_SERVER_TOOLS_FILL_HOLES_H_

#include <cstddef>
#include <cstdint>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/edit.h"
#include "server/core/interrupter.h"
#include "server/core/mls.h"
#include "server/core/options.h"
#include "server/core/point_view.h"
#include "server/tools/scope.h"
#include "server/volume/distance_volume.h"

namespace scanclean {

// How the zero set of the diffused field becomes points (paper §5.7 offers both).
enum class FillExtraction {
  // Particles seeded at the zero set, relaxed by repulsion as in §4.3 with the MLS projection
  // replaced by a gradient step onto the zero set.
  kParticles,
  // The vertices of OpenVDB's mesher (a contouring method "similar to marching cubes").
  kMesh,
};

// "particles" or "mesh"; false when unknown.
bool ParseFillExtraction(std::string_view name, FillExtraction* extraction);
std::string_view FillExtractionName(FillExtraction extraction);

struct FillHolesOptions {
  // The largest hole filled: its diameter (twice the largest distance from the rim's centre to
  // the rim) in sample spacings s (the scope's sqrt(area per point)), in (0, kMaxSize]. The
  // default closes holes 40 spacings across with room to spare.
  double max_size = 64.0;
  // Voxel edge of the distance volume in the scan's (world) units; 0 (auto): voxel_scale * s.
  double voxel = 0.0;
  // Voxel edge as a multiple of s when `voxel` is 0, in [kMinVoxelScale, kMaxVoxelScale].
  double voxel_scale = 1.0;
  // Half-width of the narrow band in voxels: a voxel with a sample within band * voxel is
  // observed (its MLS distance is kept); others are unknown and diffused. In [1, kMaxBand].
  // Holes narrower than about twice the band stay (the spray can's job, §5.6).
  double band = 2.0;
  // Extraction of the zero set.
  FillExtraction extract = FillExtraction::kParticles;
  // Relaxation iterations of the particles (ignored by the mesh), in [0, kMaxIterations].
  int iterations = 10;
  // New points only where points are missing: at least gap * s from every original point, in
  // [kMinGap, kMaxGap].
  double gap = 0.7;
  // The diffusion: its method (conjugate gradients or the sweeps), iterations, tolerance.
  DiffusionOptions diffusion;
  // The MLS surface whose signed distance fills the narrow band (paper §4.2): the paper's
  // adaptive h at 2x the k-neighbour spacing, as measured in docs/tools/fill_holes.md (the
  // scale chosen from the data, MlsOptions' default, is not evaluated for this tool).
  MlsOptions mls = {.h_scale = 2.0};
  // Neighbours of the normal estimate where the scan has no normals (the sign of the distance
  // needs oriented normals), in [kMinNormalK, kMaxNormalK].
  int normal_k = 16;
  // Original points whose colours and attributes are blended into a new point, in
  // [1, kMaxAttributeK].
  int attribute_k = 8;
  // Memory the request may use for its grids and surfaces (MiB), in [1, kMaxMemoryMib];
  // a request needing more is refused with ResourceExhausted before it allocates.
  int memory_mib = 2048;
  // Worker threads; 0 uses every core. The result does not depend on it.
  int threads = 0;

  static constexpr double kMaxSize = 10000.0;
  static constexpr double kMinVoxelScale = 0.25;
  static constexpr double kMaxVoxelScale = 8.0;
  static constexpr double kMaxBand = 8.0;
  static constexpr int kMaxIterations = 1000;
  static constexpr double kMinGap = 0.1;
  static constexpr double kMaxGap = 4.0;
  static constexpr int kMinNormalK = 3;
  static constexpr int kMaxNormalK = 256;
  static constexpr int kMaxAttributeK = 64;
  static constexpr int kMaxMemoryMib = 1 << 20;
};

// The options of `fill-holes`, declared once: max_size, voxel (auto: from the spacing),
// voxel_scale, band, extract, iterations, gap, the diffusion keys diffusion,
// diffusion_iterations and diffusion_tolerance (DiffusionOptionList), the MLS keys degree,
// shrink, h, h_scale and k (MlsOptionList), normal_k, attribute_k, memory_mib, threads.
const OptionList<FillHolesOptions>& FillHolesOptionList();

// InvalidArgument naming the field and its bound (the MLS surface's as "mls.<key>").
absl::Status Validate(const FillHolesOptions& options);

// What one request found and did.
struct FillHolesReport {
  double spacing = 0.0;               // s (world units)
  double voxel = 0.0;                 // voxel edge of the distance volume (world units)
  std::size_t rims = 0;               // connected rims found (holes, open borders, gaps)
  std::size_t holes = 0;              // of which closed holes
  std::size_t too_large = 0;          // holes above max_size
  std::size_t outside = 0;            // holes outside the region (brush, selection)
  std::size_t filled = 0;             // holes the diffusion ran for
  std::size_t groups = 0;             // volumes (holes whose domains overlap share one)
  std::size_t voxels = 0;             // voxels of all volumes
  std::size_t known = 0;              // voxels in the narrow band
  std::size_t unknown = 0;            // voxels diffused
  int iterations = 0;                 // diffusion iterations (or sweeps) over all volumes
  bool converged = true;              // every diffusion ended below its tolerance
  std::size_t normals_estimated = 0;  // samples whose normal was estimated (scan without)
  std::size_t candidates = 0;         // zero-set points in the holes before the gap test
  std::size_t added = 0;              // new points in the Edit
  std::size_t memory_bytes = 0;       // the estimate checked against memory_mib
  MlsStats mls;                       // outcomes of the narrow band's projections
};

// Fills the holes of `view.points` (paper §5.7) and returns an Edit that only adds points:
//  1. s = the sample spacing of the scope; rims are found on a grid of 2 s voxels (where the
//     band is open, DetectRims in server/volume/hole_detection.h), and a rim is a hole when it
//     closes around its centre with its open side inwards;
//  2. holes up to max_size, in the region, get a ball of voxels (edge `voxel`) around them;
//     holes whose balls overlap share one sparse OpenVDB volume;
//  3. every voxel with a sample within band * voxel gets its signed distance to the MLS surface
//     of the points (ComputeNarrowBand; the sign from the sample normals, estimated first over
//     the volume's samples where the scan has none); the other voxels are unknown;
//  4. the unknown voxels are filled by iterated convolution with the known ones fixed
//     (DistanceVolume::Diffuse), so the holes close;
//  5. the zero set is extracted where it runs through the holes (within band + 1 voxels of an
//     unknown voxel next to a sign change): OpenVDB's mesher, or particles on the zero set
//     relaxed as §4.3 (`extract`); a point is kept only `gap` * s or farther from every
//     original point: new points only where points are missing.
// New points get the field's gradient as normal (when the set has normals), a splat radius
// from their spacing among the original and new points times the originals' ratio of radius to
// spacing (when the set has radii), and colours and attributes interpolated from their
// `attribute_k` nearest original points (AppendInterpolated).
//
// Scope: kAll fills every hole; kBrush fills the holes that have rim inside the brush, with
// new points only inside it (the diffusion's region constraint of the paper's Fig. 17);
// kSelection fills the holes whose rim is at least half selected points.
//
// Memory: before any grid is allocated the need is estimated (rim detection from the samples,
// then the volumes from their domains); above options.memory_mib the request is refused with
// ResourceExhausted naming the need and the bound. Empty input (no points, no holes) yields an
// empty Edit. Threading: parallel inside every stage, the result independent of `threads`.
// Progress goes to the interrupter ("fill-holes", 0..1); cancellation at any point yields
// absl::CancelledError and no Edit (nothing changed).
//
// The Edit's `stats` carry the report's counters ("rims", "holes", "too_large", "filled",
// "voxels", "unknown", "iterations", "added", "spacing", "voxel", ...).
absl::StatusOr<Edit> FillHolesByDiffusion(const PointView& view, const ToolScope& scope,
                                          const FillHolesOptions& options,
                                          const Interrupter* interrupter = nullptr,
                                          FillHolesReport* report = nullptr);

// The distance volume of each filled hole group, for previews (paper Figs. 10-11): slices
// through the centre of each group's first hole, perpendicular to the axis that lies closest
// to the hole's tangent plane, before and after the diffusion.
struct FillHolesPreview {
  struct Group {
    Eigen::Vector3d center;  // world coordinates of the slice's hole
    VolumeSlice band;        // the narrow band (unknown voxels at 0)
    VolumeSlice diffused;    // after the diffusion
  };
  std::vector<Group> groups;
  FillHolesReport report;
};

// Runs steps 1-4 of FillHolesByDiffusion (no points are made) and returns the slices.
absl::StatusOr<FillHolesPreview> PreviewFillHoles(const PointView& view, const ToolScope& scope,
                                                  const FillHolesOptions& options,
                                                  const Interrupter* interrupter = nullptr);

class ToolDefinition;
// The registry entry of `fill-holes`.
const ToolDefinition& FillHolesTool();

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_TOOLS_FILL_HOLES_H_
