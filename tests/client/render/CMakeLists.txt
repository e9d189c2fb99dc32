# The splat renderer (client/render): pictures of analytic scenes, PNG in and out.
scanclean_test(render_test
  SOURCES render_test.cc slice_image_test.cc
  LIBS scanclean_render scanclean_core)
