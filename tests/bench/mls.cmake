# MLS projection (paper §4.2): one projection on a 1M-point noisy height field, a brush
# smoothing of ~10k points and a full-scope smoothing of the 1M points.
add_executable(mls_bench ${CMAKE_CURRENT_SOURCE_DIR}/mls_bench.cc
               ${CMAKE_CURRENT_SOURCE_DIR}/bench_main.cc)
target_compile_options(mls_bench PRIVATE ${SCANCLEAN_WARNINGS})
target_link_libraries(mls_bench PRIVATE scanclean_tools benchmark::benchmark)
