cmake_minimum_required(VERSION 3.25)
project(scanclean VERSION 0.1.0 LANGUAGES C CXX)

# One library target per layer (see docs/architecture.md); each links only the layers below it.
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

option(SCANCLEAN_WERROR "Treat warnings as errors" OFF)
option(SCANCLEAN_BUILD_TESTS "Build unit, service and integration tests" ON)
option(SCANCLEAN_BUILD_BENCH "Build benchmarks (tests/bench)" ON)
option(SCANCLEAN_BUILD_FUZZ "Build libFuzzer targets (needs clang)" OFF)

set(SCANCLEAN_WARNINGS -Wall -Wextra -Wpedantic -Wshadow=local -Wno-unused-parameter)
if(SCANCLEAN_WERROR)
  list(APPEND SCANCLEAN_WARNINGS -Werror)
  # GCC 12 at -O3 reports -Wrestrict inside std::string assignments that cannot overlap (a
  # known false positive of its inliner); it stays a warning there instead of stopping the build.
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_GREATER_EQUAL 12
     AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13)
    list(APPEND SCANCLEAN_WARNINGS -Wno-error=restrict)
  endif()
endif()

list(APPEND CMAKE_MODULE_PATH "/usr/lib/x86_64-linux-gnu/cmake/OpenVDB")
find_package(Threads REQUIRED)
find_package(absl CONFIG REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(TBB REQUIRED)
# OpenVDB's module needs Boost.Iostreams (libboost-iostreams-dev); only server/volume uses it.
find_package(OpenVDB REQUIRED)
find_package(liblzf CONFIG REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
find_package(spdlog REQUIRED)
find_package(SQLite3 REQUIRED)
find_package(PNG REQUIRED)
find_path(NANOFLANN_INCLUDE_DIR nanoflann.hpp REQUIRED)
find_path(FAST_FLOAT_INCLUDE_DIR fast_float/fast_float.h REQUIRED)

# Adds a library target for one layer with the project's warnings.
function(scanclean_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;PUBLIC;PRIVATE" ${ARGN})
  add_library(${name} STATIC ${ARG_SOURCES})
  target_include_directories(${name} PUBLIC ${PROJECT_SOURCE_DIR})
  target_compile_options(${name} PRIVATE ${SCANCLEAN_WARNINGS})
  target_link_libraries(${name} PUBLIC ${ARG_PUBLIC} PRIVATE ${ARG_PRIVATE})
endfunction()

if(SCANCLEAN_BUILD_FUZZ)
  # libFuzzer build (scripts/fuzz.sh, clang): instrument every library for coverage and the
  # sanitizers; the fuzz targets add the libFuzzer main at link time.
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

add_subdirectory(server/core)
add_subdirectory(server/volume)
add_subdirectory(server/tools)
add_subdirectory(server/session)
add_subdirectory(client/render)
add_subdirectory(client/cli)
# The gRPC service, its server binary and client library (skipped by fuzzing builds).
if(NOT SCANCLEAN_BUILD_FUZZ)
  add_subdirectory(proto)
  add_subdirectory(server/service)
  add_subdirectory(server)
  add_subdirectory(client/lib)
  add_subdirectory(client/viewer)
endif()

if(SCANCLEAN_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  include(GoogleTest)
  # Adds one GoogleTest executable and registers its tests with ctest.
  function(scanclean_test name)
    cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
    add_executable(${name} ${ARG_SOURCES})
    target_compile_options(${name} PRIVATE ${SCANCLEAN_WARNINGS})
    target_compile_definitions(${name} PRIVATE
      SCANCLEAN_SHARED_DIR="${PROJECT_SOURCE_DIR}/../shared")
    target_link_libraries(${name} PRIVATE ${ARG_LIBS} GTest::gtest GTest::gtest_main)
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600)
  endfunction()
  add_subdirectory(tests)
endif()
if(SCANCLEAN_BUILD_FUZZ AND NOT SCANCLEAN_BUILD_TESTS)
  add_subdirectory(tests/fuzz)
endif()
