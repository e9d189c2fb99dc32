# Command-line tests: python3 (standard library only) driving the real `scanclean` binary.
find_package(Python3 COMPONENTS Interpreter REQUIRED)

add_test(NAME cli_generated
  COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/cli_generated_test.py
          --scanclean $<TARGET_FILE:scanclean>)
set_tests_properties(cli_generated PROPERTIES TIMEOUT 600)

add_test(NAME cli_real_scan
  COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/cli_real_scan_test.py
          --scanclean $<TARGET_FILE:scanclean> --shared ${PROJECT_SOURCE_DIR}/../shared)
set_tests_properties(cli_real_scan PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 600)

# Remote mode and `watch` against a real scanclean-server on 127.0.0.1 (a free port).
add_test(NAME cli_remote
  COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/cli_remote_test.py
          --scanclean $<TARGET_FILE:scanclean> --server $<TARGET_FILE:scanclean-server>)
set_tests_properties(cli_remote PROPERTIES TIMEOUT 900)

# `classify` (outlier preview) embedded and remote, its --out file and the server's score cache.
add_test(NAME cli_classify
  COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/cli_classify_test.py
          --scanclean $<TARGET_FILE:scanclean> --server $<TARGET_FILE:scanclean-server>)
set_tests_properties(cli_classify PROPERTIES TIMEOUT 600)

# The parameter table of each docs/tools page against `scanclean tools --markdown TOOL`.
add_test(NAME docs_tool_params
  COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/docs_params_test.py
          --scanclean $<TARGET_FILE:scanclean> --docs ${PROJECT_SOURCE_DIR}/docs/tools)
set_tests_properties(docs_tool_params PROPERTIES TIMEOUT 120)
