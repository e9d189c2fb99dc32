# The viewer's headless script mode under Xvfb against the real server and command line
# (skipped when the shared scans or xvfb-run are absent).
set(SCANCLEAN_SYSTEM_PYTHON /usr/bin/python3 CACHE FILEPATH "Python with grpcio and protobuf")
if(TARGET scanclean-viewer AND TARGET scanclean-server AND TARGET scanclean
   AND EXISTS ${SCANCLEAN_SYSTEM_PYTHON})
  foreach(_case silhouette stroke two-viewers drag outliers cancel fill presence)
    add_test(NAME viewer_${_case}
      COMMAND ${SCANCLEAN_SYSTEM_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/test_viewer.py
        --viewer $<TARGET_FILE:scanclean-viewer> --server $<TARGET_FILE:scanclean-server>
        --scanclean $<TARGET_FILE:scanclean>
        --scan ${PROJECT_SOURCE_DIR}/../shared/data/scans/bun000.ply --case ${_case})
    set_tests_properties(viewer_${_case} PROPERTIES
      TIMEOUT 300 SKIP_RETURN_CODE 77 LABELS integration)
  endforeach()
endif()

if(TARGET scanclean_viewer_core)
  scanclean_test(viewer_core_test SOURCES viewer_core_test.cc LIBS scanclean_viewer_core)
  scanclean_test(brush_control_test SOURCES brush_control_test.cc LIBS scanclean_viewer_core)
  scanclean_test(viewer_panels_test SOURCES panels_test.cc LIBS scanclean_viewer_core)
endif()
