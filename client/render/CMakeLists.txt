# scanclean_render: the software splat renderer (z-buffered discs, PNG output, no display).
scanclean_library(scanclean_render
  SOURCES
    image.cc
    splat_renderer.cc
    slice_image.cc
  PUBLIC
    scanclean_core
  PRIVATE
    PNG::PNG absl::strings absl::str_format
)
