# The evaluation family (tests/bench/eval_family.h): members drawn from a seed with exact
# distances to their true surfaces, labels and known density; linked by mls_eval and
# outlier_eval, and tested by eval_family_test (fast, in ctest).
add_library(eval_family STATIC ${CMAKE_CURRENT_SOURCE_DIR}/eval_family.cc)
target_include_directories(eval_family PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_options(eval_family PRIVATE ${SCANCLEAN_WARNINGS})
target_link_libraries(eval_family PUBLIC scanclean_core absl::strings absl::str_format)
scanclean_test(eval_family_test
  SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/eval_family_test.cc
  LIBS eval_family)
