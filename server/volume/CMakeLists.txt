# scanclean_volume: the only code that includes OpenVDB (sparse voxel grids for hole filling,
# paper §5.7): rim detection, the narrow-band signed distance to the MLS surface, diffusion and
# the zero set. Its headers are plain data; OpenVDB stays in the .cc files (slow to compile).
scanclean_library(scanclean_volume
  SOURCES
    hole_detection.cc
    distance_volume.cc
    narrow_band.cc
    zero_set.cc
  PUBLIC
    scanclean_core absl::status absl::statusor absl::strings
  PRIVATE
    OpenVDB::openvdb TBB::tbb
)
