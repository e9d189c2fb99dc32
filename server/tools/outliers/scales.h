// The neighbourhood of outlier classification chosen from the data (docs/tools/outliers.md,
// "Scales from the data"): the cluster skip l of paper §5.3.4 from the k-nearest-distance
// profiles of a sample of the scope. Internal to the outliers tool.
#ifndef SCANCLEAN_SERVER_TOOLS_OUTLIERS_SCALES_H_
#define SCANCLEAN_SERVER_TOOLS_OUTLIERS_SCALES_H_

#include <Eigen/Core>
#include <cstddef>
#include <span>
#include <vector>

#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/point_view.h"
#include "server/core/types.h"
#include "server/tools/outliers/outliers.h"

namespace scanclean::outliers_internal {

// k from the data: the probes' roughness is the RMS distance of a probe and its
// kPatchNeighbours nearest to their least-squares plane; its median over the probes, in units
// of the median nearest-neighbour distance, is the scope's roughness. Rougher than kRoughPatch
// (noise about a third of the spacing and more) the plane fit and the spacing statistic need
// the larger neighbourhood kRoughK to tell an outlier from the noise; quieter scans keep kQuietK
// (the paper's 16), whose rows stay inside thin features and near creases.
inline constexpr int kPatchNeighbours = 16;
inline constexpr double kRoughPatch = 0.3;
inline constexpr int kQuietK = OutlierOptions::kPaperK;
inline constexpr int kRoughK = 32;

// The RMS distance to their least-squares plane of the first kPatchNeighbours + 1 points of
// `found` (a probe's profile, itself first), NaN when there are fewer or they are not spread
// over a plane. `patch` is scratch space.
float PatchRoughness(std::span<const Eigen::Vector3f> positions, std::span<const Neighbor> found,
                     std::vector<Eigen::Vector3d>* patch);

// The k for a scope of roughness `roughness` (see kRoughPatch).
int KFromRoughness(double roughness);

// Neighbours of each probe's distance profile.
inline constexpr int kProfileLength = 48;
// A probe's first j neighbours form a tight group when d_j^2 < kGroupDensity * (j / K) * d_K^2
// (K = kProfileLength): on a surface sampled uniformly, d_j^2 / d_K^2 is about j / K, so the
// group is at least 1 / kGroupDensity times denser than the surface around it.
inline constexpr double kGroupDensity = 0.3;
// Groups of fewer mates than this (besides the probe) are not counted: small groups occur by
// chance on any sampled surface.
inline constexpr int kMinMates = 4;
// The skip is this quantile of the counted groups' mates times kSkipMargin (a group's outer
// members often pass the test with fewer mates than the group has), within
// [kMinAutoSkip, kMaxAutoSkip].
inline constexpr double kGroupQuantile = 0.995;
inline constexpr double kSkipMargin = 1.5;
inline constexpr int kMinAutoSkip = 8;
inline constexpr int kMaxAutoSkip = 32;
// Probes: every m-th scope point (slot order) such that about max(kMinProbes, n /
// kProbeDivisor) of the n scope points are probed (all of them for small scopes).
inline constexpr std::size_t kMinProbes = 8192;
inline constexpr std::size_t kProbeDivisor = 64;

// The mates of the largest tight group around the probe whose squared distances to its
// kProfileLength nearest others are `dist2` (ascending): the largest j with
// d_j^2 < kGroupDensity * (j / K) * d_K^2, or 0 when there is none, when the profile is
// shorter than kProfileLength or when its last distance is 0.
int TightGroupMates(std::span<const float> dist2);

// The skip from the probes' mates (see the constants above). `*quantile` gets the mates'
// quantile the skip is taken from (0 when no group was counted).
int SkipFromMates(std::span<const int> mates, int* quantile);

// k and the skip (options.k and options.skip, or chosen from the data when unset) for the
// live scope slots `scope` (ascending) of `view`. The probes' neighbours come from the session
// grid when it indexes every point (the whole-set and brush paths then agree exactly), else
// from a k-d tree over the set. Cancellation yields absl::CancelledError.
absl::StatusOr<OutlierScales> ChooseScales(const PointView& view, std::span<const Slot> scope,
                                           const OutlierOptions& options,
                                           const Interrupter* interrupter);

}  // namespace scanclean::outliers_internal

#endif  // SCANCLEAN_SERVER_TOOLS_OUTLIERS_SCALES_H_
