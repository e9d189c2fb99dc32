# Outlier preview: a slider move over 1M cached scores (recombination, threshold and percent
# cuts, quantisation) and a brush-confined classification of ~10k points in a 1M-point session.
add_executable(outliers_bench ${CMAKE_CURRENT_SOURCE_DIR}/outliers_bench.cc
               ${CMAKE_CURRENT_SOURCE_DIR}/bench_main.cc)
target_compile_options(outliers_bench PRIVATE ${SCANCLEAN_WARNINGS})
target_link_libraries(outliers_bench PRIVATE scanclean_session benchmark::benchmark)
