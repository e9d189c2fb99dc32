# Point file formats: round trips, hand-made files for every variant, bad input.
scanclean_test(core_io_test
  SOURCES
    io/interop_test.cc
    io/ply_test.cc
    io/pcd_test.cc
    io/las_test.cc
    io/text_test.cc
  LIBS scanclean_core liblzf::liblzf absl::strings)

# The shared real scans load with their documented point counts (skips without the data).
scanclean_test(core_io_real_scans_test
  SOURCES io/real_scans_test.cc
  LIBS scanclean_core)

# Every reader x every writer, each written file read back by independent readers (Open3D, the
# numpy PLY/PCD/LAS readers in the script); the real scans join when ../shared has them.
find_package(Python3 COMPONENTS Interpreter REQUIRED)
add_test(NAME core_io_roundtrip_matrix
  COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/io/roundtrip_matrix_test.py
          --scanclean $<TARGET_FILE:scanclean> --shared ${PROJECT_SOURCE_DIR}/../shared)
set_tests_properties(core_io_roundtrip_matrix PROPERTIES TIMEOUT 900)
