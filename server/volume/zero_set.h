// Points on the zero set of a distance volume (paper §5.7): particles moved onto it by a
// gradient step and relaxed by repulsion as in §4.3, with the MLS projection replaced by that
// step, and normals from the field's gradient.
#ifndef SCANCLEAN_SERVER_VOLUME_ZERO_SET_H_
#define SCANCLEAN_SERVER_VOLUME_ZERO_SET_H_

#include <Eigen/Core>
#include <span>
#include <vector>

#include "absl/status/status.h"
#include "server/core/interrupter.h"
#include "server/volume/distance_volume.h"

namespace scanclean {

// Moves `x` onto the zero set of `volume`'s trilinear field by Newton steps along the gradient,
// x <- x - phi(x) grad / |grad|^2, each at most `max_step` long (local units); stops after
// `steps` steps or when |phi| < 1e-4 voxel. Returns false (x unchanged) when x leaves the
// domain or the gradient vanishes.
bool ProjectToZeroSet(const DistanceVolume& volume, int steps, float max_step, Eigen::Vector3f* x);

// The unit gradient of the field at `x`, or zero when it cannot be sampled or vanishes.
Eigen::Vector3f ZeroSetNormal(const DistanceVolume& volume, const Eigen::Vector3f& x);

struct ZeroSetRelaxOptions {
  float radius = 1.0f;  // repulsion radius r of paper eq. 1 (local units), > 0
  // Force constant times time step: a particle moves by step * sum of k (r - d) over its
  // neighbours, at most r / 4 per iteration; in (0, 0.5].
  float step = 0.2f;
  int iterations = 10;  // Euler steps, each followed by the projection onto the zero set
  int threads = 0;      // worker threads, 0 = all cores
};

// Point relaxation (paper §4.3) of `particles` on the zero set: every particle is repelled by
// the particles and the `fixed` points within `radius` (eq. 1), moved by an explicit Euler
// step, and projected back onto the zero set; `fixed` points never move. Jacobi style (all
// forces from the positions of the previous iteration), so the result does not depend on the
// order of the particles or on `threads`. A particle whose projection fails keeps its previous
// position. Cancellation yields absl::CancelledError (particles part-way).
absl::Status RelaxOnZeroSet(const DistanceVolume& volume, std::span<const Eigen::Vector3f> fixed,
                            const ZeroSetRelaxOptions& options, const Interrupter* interrupter,
                            std::vector<Eigen::Vector3f>* particles);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_VOLUME_ZERO_SET_H_
