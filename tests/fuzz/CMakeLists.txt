# Fuzz targets of the point file readers. With SCANCLEAN_BUILD_FUZZ (clang) they are libFuzzer
# binaries (scripts/fuzz.sh runs them); otherwise each becomes a replay executable that ctest
# runs over the seed corpus in corpus/<format>/.
set(SCANCLEAN_FUZZ_TARGETS ply pcd las)
foreach(format IN LISTS SCANCLEAN_FUZZ_TARGETS)
  if(SCANCLEAN_BUILD_FUZZ)
    add_executable(${format}_fuzz ${format}_fuzz.cc)
    target_link_options(${format}_fuzz PRIVATE -fsanitize=fuzzer,address,undefined)
  else()
    add_executable(${format}_fuzz ${format}_fuzz.cc replay_main.cc)
    if(SCANCLEAN_BUILD_TESTS)
      add_test(NAME ${format}_fuzz_replay
               COMMAND ${format}_fuzz ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${format})
    endif()
  endif()
  target_compile_options(${format}_fuzz PRIVATE ${SCANCLEAN_WARNINGS})
  target_link_libraries(${format}_fuzz PRIVATE scanclean_core)
endforeach()
