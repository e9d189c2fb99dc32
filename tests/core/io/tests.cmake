# Point file formats: round trips, hand-made files for every variant, bad input.
scanclean_test(core_io_test
  SOURCES
    io/ply_test.cc
    io/pcd_test.cc
    io/las_test.cc
    io/text_test.cc
  LIBS scanclean_core liblzf::liblzf)

# The shared real scans load with their documented point counts (skips without the data).
scanclean_test(core_io_real_scans_test
  SOURCES io/real_scans_test.cc
  LIBS scanclean_core)
