# Integration tests: the real scanclean-server binary driven from Python over gRPC.
# They need Debian's python3-grpcio and python3-protobuf, i.e. the system interpreter.
set(SCANCLEAN_SYSTEM_PYTHON /usr/bin/python3 CACHE FILEPATH "Python with grpcio and protobuf")

if(TARGET scanclean_proto_python AND TARGET scanclean-server AND EXISTS ${SCANCLEAN_SYSTEM_PYTHON})
  set(_script ${CMAKE_CURRENT_SOURCE_DIR}/test_service.py)
  add_test(NAME integration_service_generated
    COMMAND ${SCANCLEAN_SYSTEM_PYTHON} ${_script}
      --server $<TARGET_FILE:scanclean-server> --stubs ${SCANCLEAN_PROTO_PYTHON_DIR}
      --generated)
  add_test(NAME integration_service_bunny
    COMMAND ${SCANCLEAN_SYSTEM_PYTHON} ${_script}
      --server $<TARGET_FILE:scanclean-server> --stubs ${SCANCLEAN_PROTO_PYTHON_DIR}
      --scan ${PROJECT_SOURCE_DIR}/../shared/data/scans/bun000.ply)
  set_tests_properties(integration_service_generated integration_service_bunny PROPERTIES
    TIMEOUT 600 SKIP_RETURN_CODE 77 LABELS integration)
  # Ten SIGKILL rounds with several clients: no acknowledged edit lost.
  add_test(NAME integration_crash_recovery
    COMMAND ${SCANCLEAN_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_crash_recovery.py
      --server $<TARGET_FILE:scanclean-server> --stubs ${SCANCLEAN_PROTO_PYTHON_DIR}
      --rounds 10)
  set_tests_properties(integration_crash_recovery PROPERTIES TIMEOUT 300 LABELS integration)
endif()

# A signal stops the server at any moment, startup included; the drain before it.
if(TARGET scanclean_proto_python AND TARGET scanclean-server AND EXISTS ${SCANCLEAN_SYSTEM_PYTHON})
  add_test(NAME integration_signals
    COMMAND ${SCANCLEAN_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_signals.py
      --server $<TARGET_FILE:scanclean-server> --stubs ${SCANCLEAN_PROTO_PYTHON_DIR})
  set_tests_properties(integration_signals PROPERTIES TIMEOUT 600 LABELS integration)
endif()

# TLS, tokens and roles against the real binary (certificates made with openssl at test time),
# from Python and from the command line.
if(TARGET scanclean_proto_python AND TARGET scanclean-server AND TARGET scanclean
   AND EXISTS ${SCANCLEAN_SYSTEM_PYTHON})
  add_test(NAME integration_security
    COMMAND ${SCANCLEAN_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_security.py
      --server $<TARGET_FILE:scanclean-server> --scanclean $<TARGET_FILE:scanclean>
      --stubs ${SCANCLEAN_PROTO_PYTHON_DIR})
  set_tests_properties(integration_security PROPERTIES TIMEOUT 600 LABELS integration)
endif()

# The store fails per session: damaged files, a lost write-ahead log, a backup while editing.
if(TARGET scanclean_proto_python AND TARGET scanclean-server AND TARGET scanclean
   AND EXISTS ${SCANCLEAN_SYSTEM_PYTHON})
  add_test(NAME integration_store
    COMMAND ${SCANCLEAN_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_store.py
      --server $<TARGET_FILE:scanclean-server> --scanclean $<TARGET_FILE:scanclean>
      --stubs ${SCANCLEAN_PROTO_PYTHON_DIR})
  set_tests_properties(integration_store PROPERTIES TIMEOUT 300 LABELS integration)
endif()

# The paper's Fig. 12 (hole filling) and Fig. 13 (bump removal) workflows through the
# `scanclean` command line on a real range scan (skipped when the shared scans are absent).
if(TARGET scanclean AND EXISTS ${SCANCLEAN_SYSTEM_PYTHON})
  foreach(_fig fig12_hole_fill fig13_bump_removal)
    add_test(NAME integration_${_fig}
      COMMAND ${SCANCLEAN_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/${_fig}.py
        --scanclean $<TARGET_FILE:scanclean>
        --scan ${PROJECT_SOURCE_DIR}/../shared/data/scans/bun000.ply)
    set_tests_properties(integration_${_fig} PROPERTIES
      TIMEOUT 120 SKIP_RETURN_CODE 77 LABELS integration)
  endforeach()
endif()
