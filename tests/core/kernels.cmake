# Smallest enclosing sphere and least-squares plane kernels.
scanclean_test(geometry_kernels_test
  SOURCES miniball_test.cc plane_fit_test.cc
  LIBS scanclean_core)
