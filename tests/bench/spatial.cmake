# Spatial structures: kNN graph vs a plain nanoflann loop, hash-grid query rates and memory.
add_executable(spatial_bench ${CMAKE_CURRENT_SOURCE_DIR}/spatial_bench.cc)
target_compile_options(spatial_bench PRIVATE ${SCANCLEAN_WARNINGS})
target_include_directories(spatial_bench PRIVATE ${NANOFLANN_INCLUDE_DIR})
target_link_libraries(spatial_bench PRIVATE scanclean_core TBB::tbb benchmark::benchmark benchmark::benchmark_main)
