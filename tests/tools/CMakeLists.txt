# Tool tests: analytic references, brute-force oracles, edge cases, validation, determinism,
# cancellation and invariants for every tool, plus the registry.
scanclean_test(tools_test
  SOURCES
    eraser_test.cc
    registry_test.cc
    normals_tool_test.cc
    radii_tool_test.cc
  LIBS scanclean_tools GTest::gmock)

# Outlier removal (paper §5.3).
scanclean_test(outliers_test
  SOURCES outliers/outliers_test.cc
  LIBS scanclean_tools)

# The neighbourhood, noise floor and calibration outlier removal chooses from the data.
scanclean_test(outlier_scales_test
  SOURCES outliers/scales_test.cc
  LIBS scanclean_tools)

# The removal cut of outlier removal (paper §5.3.4) against a sorting oracle.
scanclean_test(outlier_select_test
  SOURCES outliers/select_test.cc
  LIBS scanclean_tools)

# MLS smoother (paper §5.4).
scanclean_test(smoother_test
  SOURCES smoother_test.cc
  LIBS scanclean_tools)

# Point relaxation (paper §4.3, §5.5).
scanclean_test(relax_test
  SOURCES relax_test.cc
  LIBS scanclean_tools)

# MLS spray can (paper §5.6).
scanclean_test(spray_test
  SOURCES spray_test.cc
  LIBS scanclean_tools GTest::gmock)

# The smoother and spray tests again on the MLS's eight-lane passes (AVX2 and FMA without
# AVX-512) and four-lane passes (no AVX2 and FMA).
foreach(t smoother_test spray_test)
  gtest_discover_tests(${t} TEST_SUFFIX .eight_lanes DISCOVERY_TIMEOUT 60
    PROPERTIES TIMEOUT 600 ENVIRONMENT SCANCLEAN_SIMD=avx2)
  gtest_discover_tests(${t} TEST_SUFFIX .four_lanes DISCOVERY_TIMEOUT 60
    PROPERTIES TIMEOUT 600 ENVIRONMENT SCANCLEAN_SIMD=baseline)
endforeach()

# Automatic hole filling by volumetric diffusion (paper §5.7); the cancellation test runs it
# through a session.
scanclean_test(fill_holes_test
  SOURCES fill_holes_test.cc
  LIBS scanclean_tools scanclean_session GTest::gmock)
