# Session layer: resident memory per point and the cost of an eraser stroke (with and without
# the SQLite store) in 200k- and 2M-point sessions.
add_executable(session_bench ${CMAKE_CURRENT_SOURCE_DIR}/session_bench.cc)
target_compile_options(session_bench PRIVATE ${SCANCLEAN_WARNINGS})
target_link_libraries(session_bench PRIVATE scanclean_session benchmark::benchmark)
