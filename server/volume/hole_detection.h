// Where the narrow band around a point sample is open (paper §5.7: "we detect holes in the
// distance field"): the rims of the holes, found on a sparse voxel grid of the samples, each
// with its centre, size and orientation, so that the diffusion can run where a hole is.
#ifndef SCANCLEAN_SERVER_VOLUME_HOLE_DETECTION_H_
#define SCANCLEAN_SERVER_VOLUME_HOLE_DETECTION_H_

#include <Eigen/Core>
#include <cstddef>
#include <span>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/core/interrupter.h"

namespace scanclean {

struct HoleDetectionOptions {
  // Edge of the detection voxels (local units), > 0: about twice the sample spacing, so that
  // every voxel over a sampled surface holds samples.
  float voxel = 1.0f;
  // Radius (voxels) of the neighbourhood whose samples a voxel looks at, in [1, 4].
  int reach = 2;
  // A voxel is on a rim when the samples of its neighbourhood, seen in its tangent plane, leave
  // an angular gap at least this wide (degrees, (0, 360)). A straight border leaves 180.
  double rim_gap_deg = 110.0;
  // A rim is closed (a hole, not a ragged piece of an open border) when, seen from its centre
  // in the plane fitted to its points, it leaves no gap wider than this (degrees, (0, 360)).
  double closure_gap_deg = 135.0;
  // Rims of fewer voxels are ignored (sampling gaps, small clusters), >= 1.
  int min_rim_voxels = 5;
  int threads = 0;  // worker threads, 0 = all cores
};

// InvalidArgument naming the field and its bound.
absl::Status Validate(const HoleDetectionOptions& options);

// One rim: a connected set of rim voxels.
struct DetectedRim {
  Eigen::Vector3f center = Eigen::Vector3f::Zero();   // mean of the rim voxels' sample centroids
  Eigen::Vector3f normal = Eigen::Vector3f::UnitZ();  // unit mean tangent-plane normal
  float radius = 0.0f;             // largest distance from the centre to a rim voxel's centroid
  std::size_t voxels = 0;          // rim voxels
  double closure_gap_deg = 360.0;  // widest angle around the centre without rim voxels
  // Mean over the rim voxels of the cosine between the middle of a voxel's own angular gap and
  // the direction to the centre: near 1 when the unsampled side faces the centre (a hole),
  // negative when it faces away (the outer border of a sampled patch).
  double inwardness = 0.0;
  bool hole = false;                    // closed, facing inwards and at least min_rim_voxels voxels
  std::vector<Eigen::Vector3f> points;  // the rim voxels' sample centroids
};

struct HoleDetectionReport {
  std::size_t occupied_voxels = 0;  // voxels holding samples
  std::size_t rim_voxels = 0;
  std::size_t rims = 0;  // connected rims, holes or not
};

// Finds the rims of `positions` (local frame; non-finite ones skipped) on a grid of
// `options.voxel`:
//  1. every sample falls into one voxel; a voxel keeps its samples' count, mean and covariance;
//  2. a voxel's tangent plane is the mean of its samples' `normals` when given (empty span:
//     none; signs may differ) and coherent, else the plane fitted to the samples of its 3x3x3
//     neighbourhood;
//  3. a voxel is on a rim when the sample centroids of the voxels within `reach`, near its
//     tangent plane, seen from its own centroid leave an angular gap of at least rim_gap_deg
//     (the classic boundary test of point sets, on voxels);
//  4. rim voxels within two voxels of each other form one rim; each rim is a hole when it is
//     closed around its centre (closure_gap_deg), its voxels' gaps face the centre, and it has
//     min_rim_voxels voxels.
// Rims come sorted by their first voxel in the grid's order (deterministic, independent of
// `threads`). Cancellation yields absl::CancelledError.
absl::StatusOr<std::vector<DetectedRim>> DetectRims(std::span<const Eigen::Vector3f> positions,
                                                    std::span<const Eigen::Vector3f> normals,
                                                    const HoleDetectionOptions& options,
                                                    const Interrupter* interrupter = nullptr,
                                                    HoleDetectionReport* report = nullptr);

// Bytes DetectRims holds at most for `points` samples.
std::size_t EstimateRimDetectionBytes(std::size_t points);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_VOLUME_HOLE_DETECTION_H_
