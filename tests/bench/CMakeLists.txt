# Benchmarks: built by default, run by scripts/bench.sh (never by ctest).
find_package(benchmark REQUIRED)
include(${CMAKE_CURRENT_SOURCE_DIR}/spatial.cmake)
include(${CMAKE_CURRENT_SOURCE_DIR}/io.cmake)
include(${CMAKE_CURRENT_SOURCE_DIR}/session.cmake)
include(${CMAKE_CURRENT_SOURCE_DIR}/service.cmake)
