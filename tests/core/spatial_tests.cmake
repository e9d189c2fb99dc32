# Spatial structures, normals and splat radii (server/core), each against a brute-force oracle.
scanclean_test(spatial_test
  SOURCES
    hash_grid_test.cc
    kd_index_test.cc
    knn_graph_test.cc
    grid_knn_test.cc
    normals_test.cc
    splat_radii_test.cc
  LIBS scanclean_core)
