// The narrow band of a distance volume (paper §5.7): at each voxel near the samples, the signed
// distance to their MLS surface (paper §4.2, server/core/mls.h), as Weyrich et al. replace the
// range-image distances of Davis et al. 2002 by an MLS projection (after Pauly et al. 2003).
#ifndef SCANCLEAN_SERVER_VOLUME_NARROW_BAND_H_
#define SCANCLEAN_SERVER_VOLUME_NARROW_BAND_H_

#include <cstddef>

#include "absl/status/statusor.h"
#include "server/core/interrupter.h"
#include "server/core/mls.h"
#include "server/volume/distance_volume.h"

namespace scanclean {

struct NarrowBandOptions {
  // A voxel whose centre has a sample within this distance (local units) is observed: it gets
  // the signed distance to the MLS surface and is held fixed by the diffusion. Others are
  // unknown. > 0 and finite.
  float observed_radius = 1.0f;
  int threads = 0;  // worker threads, 0 = all cores
};

struct NarrowBandReport {
  std::size_t known = 0;        // voxels with a distance
  std::size_t unknown = 0;      // voxels without a sample within the observed radius
  std::size_t unprojected = 0;  // observed voxels the MLS could not project (left unknown)
  MlsStats mls;                 // outcomes of the projections
};

// Sets every domain voxel of `volume` (finalized) that has a sample of `surface` within
// `observed_radius` to kKnown with the signed distance d = (x - p') . n' from its centre x to
// its MLS projection p' with normal n', and every other voxel to kUnknown (value 0). The sign
// is the MLS normal's: oriented like the surface's sample normals (MlsSurface::Project), so
// the distance is positive on the side the normals point to; a surface without normals gives
// each voxel the fit's own deterministic sign, which is not consistent (callers estimate
// normals first). A projection that ends kUnchanged (too few samples) leaves the voxel unknown.
//
// Threading: the nearest-sample queries and projections run on `threads` workers; the result
// does not depend on the count. Cancellation yields absl::CancelledError with the states and
// values part-way (the caller discards the volume).
absl::StatusOr<NarrowBandReport> ComputeNarrowBand(const MlsSurface& surface,
                                                   const NarrowBandOptions& options,
                                                   const Interrupter* interrupter,
                                                   DistanceVolume* volume);

}  // namespace scanclean

#endif  // SCANCLEAN_SERVER_VOLUME_NARROW_BAND_H_
