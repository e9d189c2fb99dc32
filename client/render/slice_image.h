// Pictures of slices through a signed distance volume (paper Figs. 10-11: "slices of the
// distance volume reveal the narrow band"; "the volumetric representation can be previewed
// before surface reconstruction").
#ifndef SCANCLEAN_CLIENT_RENDER_SLICE_IMAGE_H_
#define SCANCLEAN_CLIENT_RENDER_SLICE_IMAGE_H_

#include <cstdint>
#include <vector>

#include "client/render/image.h"
#include "server/core/types.h"

namespace scanclean::render {

// One slice of voxels, row-major, row 0 at the bottom (the second axis grows upwards).
struct DistanceSlice {
  int width = 0;
  int height = 0;
  std::vector<float> values;
  // 0: not in the volume, 1: known (the narrow band, distances to the surface), 2: unknown
  // (no sample near; after the diffusion its value is the extrapolation).
  std::vector<std::uint8_t> state;
  float band = 1.0f;  // |value| drawn at full colour, > 0
};

struct SliceStyle {
  int pixels_per_voxel = 6;  // in [1, 64]
  // Unknown voxels in grey (the narrow band alone, before the diffusion) or in the colours of
  // their values, lighter than the known ones (after).
  bool unknown_values = true;
  Rgba background{250, 250, 250, 255};
};

// Known voxels in a diverging ramp: blue inside (negative), white on the surface, red outside;
// unknown voxels as `style` says; voxels outside the volume in the background colour; the zero
// set (a sign change of the bilinear interpolation between voxel centres) in black.
Image RenderDistanceSlice(const DistanceSlice& slice, const SliceStyle& style = {});

// The diverging ramp: t in [-1, 1] (clamped) -> blue, white at 0, red.
Rgba DivergingRamp(double t);

}  // namespace scanclean::render

#endif  // SCANCLEAN_CLIENT_RENDER_SLICE_IMAGE_H_
