# The splat renderer and the synthetic scan generator it is tested with.
scanclean_test(render_test
  SOURCES render_test.cc slice_image_test.cc
  LIBS scanclean_render scanclean_core)

scanclean_test(sample_scan_test
  SOURCES ${PROJECT_SOURCE_DIR}/tests/core/sample_scan_test.cc
  LIBS scanclean_core)
