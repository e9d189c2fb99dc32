# Data model tests.
scanclean_test(core_model_test
  SOURCES point_set_test.cc point_snapshot_test.cc edit_test.cc brush_test.cc selection_test.cc
  LIBS scanclean_core)

# Spatial structures, normals and splat radii, each against a brute-force oracle.
include(${CMAKE_CURRENT_SOURCE_DIR}/spatial_tests.cmake)

# File formats.
include(${CMAKE_CURRENT_SOURCE_DIR}/io/tests.cmake)

# Geometry kernels (smallest enclosing sphere, plane fit), against brute force.
include(${CMAKE_CURRENT_SOURCE_DIR}/kernels.cmake)

# The synthetic scan generator (known defects, fixed seeds).
scanclean_test(sample_scan_test
  SOURCES sample_scan_test.cc
  LIBS scanclean_core)

# Attribute interpolation for created and moved points (paper §5.5, §5.6).
scanclean_test(interpolate_test
  SOURCES interpolate_test.cc
  LIBS scanclean_core)

# MLS projection (paper §4.2): analytic surfaces, fallbacks, determinism.
scanclean_test(mls_test
  SOURCES mls_test.cc
  LIBS scanclean_core)

# The MLS tests again on the eight-lane passes (what a processor with AVX2 and FMA but without
# AVX-512 runs) and on the four-lane passes (a processor without AVX2 and FMA), by capping the
# vector level (server/core/simd.h).
gtest_discover_tests(mls_test TEST_SUFFIX .eight_lanes DISCOVERY_TIMEOUT 60
  PROPERTIES TIMEOUT 600 ENVIRONMENT SCANCLEAN_SIMD=avx2)
gtest_discover_tests(mls_test TEST_SUFFIX .four_lanes DISCOVERY_TIMEOUT 60
  PROPERTIES TIMEOUT 600 ENVIRONMENT SCANCLEAN_SIMD=baseline)

# Listen addresses (loopback or not) and log-safe text from clients.
scanclean_test(net_address_test
  SOURCES net_address_test.cc
  LIBS scanclean_core)
