#include "server/volume/narrow_band.h"

#include <cmath>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/core/kd_index.h"
#include "server/core/parallel.h"

namespace scanclean {
namespace {

// Voxels per block of the nearest-sample pass.
constexpr std::size_t kGrain = 1024;

}  // namespace

absl::StatusOr<NarrowBandReport> ComputeNarrowBand(const MlsSurface& surface,
                                                   const NarrowBandOptions& options,
                                                   const Interrupter* interrupter,
                                                   DistanceVolume* volume) {
  if (!(options.observed_radius > 0.0f) || !std::isfinite(options.observed_radius)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "observed_radius must be a finite distance > 0, got ", options.observed_radius));
  }
  if (volume == nullptr || !volume->finalized()) {
    return absl::FailedPreconditionError("ComputeNarrowBand needs a finalized volume");
  }
  if (WasCancelled(interrupter)) return absl::CancelledError("narrow band cancelled");
  NarrowBandReport report;
  const std::size_t n = volume->size();
  std::vector<std::uint8_t> observed(n, 0);
  if (surface.size() > 0) {
    const KdIndex& index = surface.index();
    const float r2 = options.observed_radius * options.observed_radius;
    if (!ParallelFor(n, kGrain, options.threads, interrupter,
                     [&](std::size_t begin, std::size_t end) {
                       std::vector<Neighbor> nn;
                       for (std::size_t i = begin; i < end; ++i) {
                         index.Knn(volume->center(i), 1, &nn);
                         observed[i] = !nn.empty() && nn[0].dist2 <= r2 ? 1 : 0;
                       }
                     })) {
      return absl::CancelledError("narrow band cancelled");
    }
  }
  std::vector<std::size_t> rows;
  std::vector<Eigen::Vector3f> xs;
  for (std::size_t i = 0; i < n; ++i) {
    if (observed[i] == 0) continue;
    rows.push_back(i);
    xs.push_back(volume->center(i));
  }
  ReportProgress(interrupter, "distance", 0.2);
  absl::StatusOr<std::vector<MlsProjection>> projected =
      ProjectAll(surface, xs, {}, options.threads, interrupter, &report.mls);
  if (!projected.ok()) return projected.status();
  std::span<float> values = volume->mutable_values();
  std::span<VoxelState> states = volume->mutable_states();
  for (std::size_t i = 0; i < n; ++i) {
    values[i] = 0.0f;
    states[i] = VoxelState::kUnknown;
  }
  for (std::size_t r = 0; r < rows.size(); ++r) {
    const MlsProjection& p = (*projected)[r];
    if (p.outcome == MlsOutcome::kUnchanged || !(p.normal.squaredNorm() > 0.0f)) {
      ++report.unprojected;
      continue;
    }
    values[rows[r]] = (xs[r] - p.position).dot(p.normal);
    states[rows[r]] = VoxelState::kKnown;
    ++report.known;
  }
  report.unknown = n - report.known;
  ReportProgress(interrupter, "distance", 1.0);
  return report;
}

}  // namespace scanclean
