# Command-line tests: python3 (standard library only) driving the real `scanclean` binary.
find_package(Python3 COMPONENTS Interpreter REQUIRED)

# The embedded and the remote backend given the same requests (a real server on 127.0.0.1).
if(NOT SCANCLEAN_BUILD_FUZZ)
  scanclean_test(cli_backends_test
    SOURCES backends_test.cc
    LIBS scanclean_cli scanclean_service scanclean_session scanclean_core)
endif()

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

# What a new user meets first: inputs that are not point files, unwritable outputs, exit codes,
# the keys every command shares, the progress bar on a terminal (generated scans only).
add_test(NAME cli_new_user
  COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/cli_new_user_test.py
          --scanclean $<TARGET_FILE:scanclean>)
set_tests_properties(cli_new_user PROPERTIES TIMEOUT 600)

# Every command shown in README.md and docs/**/*.md, run as written (rules in the script).
if(NOT SCANCLEAN_BUILD_FUZZ)
  add_test(NAME cli_docs
    COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/cli_docs_test.py
            --scanclean $<TARGET_FILE:scanclean> --server $<TARGET_FILE:scanclean-server>
            --repo ${PROJECT_SOURCE_DIR} --shared ${PROJECT_SOURCE_DIR}/../shared
            --bench $<TARGET_FILE_DIR:outlier_eval> --viewer $<TARGET_FILE:scanclean-viewer>)
  set_tests_properties(cli_docs PROPERTIES TIMEOUT 900)
endif()
