#include "server/volume/zero_set.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/core/kd_index.h"
#include "server/core/parallel.h"

namespace scanclean {
namespace {

// Particles per block of the parallel passes.
constexpr std::size_t kGrain = 256;
// Newton steps of the projection after every relaxation step.
constexpr int kProjectionSteps = 4;

}  // namespace

bool ProjectToZeroSet(const DistanceVolume& volume, int steps, float max_step, Eigen::Vector3f* x) {
  Eigen::Vector3f p = *x;
  const float tolerance = 1e-4f * volume.voxel();
  for (int i = 0; i < steps; ++i) {
    float value = 0.0f;
    Eigen::Vector3f gradient;
    if (!volume.Sample(p, &value, &gradient)) return false;
    if (std::abs(value) < tolerance) break;
    const float g2 = gradient.squaredNorm();
    if (!(g2 > 1e-12f)) return false;
    Eigen::Vector3f move = -(value / g2) * gradient;
    const float len = move.norm();
    if (len > max_step) move *= max_step / len;
    p += move;
  }
  float value = 0.0f;
  if (!volume.Sample(p, &value)) return false;
  *x = p;
  return true;
}

Eigen::Vector3f ZeroSetNormal(const DistanceVolume& volume, const Eigen::Vector3f& x) {
  float value = 0.0f;
  Eigen::Vector3f gradient;
  if (!volume.Sample(x, &value, &gradient) || !(gradient.squaredNorm() > 1e-12f)) {
    return Eigen::Vector3f::Zero();
  }
  return gradient.normalized();
}

absl::Status RelaxOnZeroSet(const DistanceVolume& volume, std::span<const Eigen::Vector3f> fixed,
                            const ZeroSetRelaxOptions& options, const Interrupter* interrupter,
                            std::vector<Eigen::Vector3f>* particles) {
  if (!(options.radius > 0.0f) || !std::isfinite(options.radius)) {
    return absl::InvalidArgumentError(
        absl::StrCat("radius must be a finite distance > 0, got ", options.radius));
  }
  if (!(options.step > 0.0f && options.step <= 0.5f)) {
    return absl::InvalidArgumentError(absl::StrCat("step must be in (0, 0.5], got ", options.step));
  }
  if (options.iterations < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("iterations must be >= 0, got ", options.iterations));
  }
  const float r = options.radius;
  const float max_move = 0.25f * r;
  std::vector<Eigen::Vector3f> next(particles->size());
  std::vector<Eigen::Vector3f> all;
  std::vector<Slot> ids;
  for (int it = 0; it < options.iterations; ++it) {
    if (WasCancelled(interrupter)) return absl::CancelledError("relaxation cancelled");
    const std::vector<Eigen::Vector3f>& cur = *particles;
    // The neighbour search of this iteration: a k-d tree over the particles (indices
    // [0, cur.size())) and the fixed points (cur.size() + j).
    all.assign(cur.begin(), cur.end());
    all.insert(all.end(), fixed.begin(), fixed.end());
    ids.resize(all.size());
    for (std::size_t i = 0; i < ids.size(); ++i) ids[i] = static_cast<Slot>(i);
    KdIndex index;
    if (absl::Status s = index.Build(all, ids); !s.ok()) return s;
    if (!ParallelFor(cur.size(), kGrain, options.threads, interrupter,
                     [&](std::size_t begin, std::size_t end) {
                       std::vector<Neighbor> near;
                       for (std::size_t i = begin; i < end; ++i) {
                         const Eigen::Vector3f& p = cur[i];
                         Eigen::Vector3f force = Eigen::Vector3f::Zero();
                         index.Radius(p, r, &near);
                         for (const Neighbor& n : near) {
                           if (n.slot == i) continue;
                           const Eigen::Vector3f d = p - all[n.slot];
                           const float len = d.norm();
                           if (!(len > 0.0f) || len >= r) continue;
                           force += (r - len) / len * d;  // eq. 1, k folded into the step
                         }
                         Eigen::Vector3f move = options.step * force;
                         const float m = move.norm();
                         if (m > max_move) move *= max_move / m;
                         Eigen::Vector3f x = p + move;
                         next[i] = ProjectToZeroSet(volume, kProjectionSteps, r, &x) ? x : p;
                       }
                     })) {
      return absl::CancelledError("relaxation cancelled");
    }
    particles->swap(next);
  }
  return absl::OkStatus();
}

}  // namespace scanclean
