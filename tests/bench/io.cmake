# File format import/export throughput (MB/s).
add_executable(io_bench ${CMAKE_CURRENT_SOURCE_DIR}/io_bench.cc)
target_compile_options(io_bench PRIVATE ${SCANCLEAN_WARNINGS})
target_link_libraries(io_bench PRIVATE scanclean_core benchmark::benchmark)
