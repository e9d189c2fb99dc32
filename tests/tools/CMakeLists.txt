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
  SOURCES outliers_test.cc
  LIBS scanclean_tools)
