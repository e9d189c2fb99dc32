# Smallest enclosing sphere, least-squares plane and sampling-boundary kernels.
scanclean_test(geometry_kernels_test
  SOURCES miniball_test.cc plane_fit_test.cc boundary_test.cc
  LIBS scanclean_core)

# The outlier classifier's robust row fit: the fixed-size kernel against the generic path.
scanclean_test(row_fit_test
  SOURCES row_fit_test.cc
  LIBS scanclean_core)

# Shared utilities: the radix sort of the kernels' keys, the allocator policy, the Morton
# order, the mixing hash and the memory budget.
scanclean_test(core_util_test
  SOURCES radix_sort_test.cc memory_test.cc morton_test.cc mix_test.cc memory_budget_test.cc
  LIBS scanclean_core)
