# scanclean_core: point sets, ids, edits, selections, brushes, spatial indices, normals,
# file formats. No gRPC, protobuf, spdlog, OpenVDB or SQLite here.
include(${CMAKE_CURRENT_SOURCE_DIR}/io/sources.cmake)  # sets SCANCLEAN_CORE_IO_SOURCES

scanclean_library(scanclean_core
  SOURCES
    types.cc
    point_set.cc
    point_snapshot.cc
    edit.cc
    brush.cc
    selection.cc
    hash_grid.cc
    spatial_order.cc
    cell_size.cc
    kd_index.cc
    knn_graph.cc
    grid_knn.cc
    parallel.cc
    radix_sort.cc
    memory.cc
    net_address.cc
    log_text.cc
    memory_budget.cc
    normals.cc
    splat_radii.cc
    spacing.cc
    sample_scan.cc
    miniball.cc
    boundary.cc
    plane_fit.cc
    row_fit.cc
    scores.cc
    mls.cc
    mls_kernels.cc
    mls_passes.cc
    mls_project.cc
    mls_scales.cc
    mls_surface.cc
    options.cc
    interpolate.cc
    simd.cc
    ${SCANCLEAN_CORE_IO_SOURCES}
  PUBLIC
    Eigen3::Eigen absl::status absl::statusor absl::strings absl::str_format absl::span
  PRIVATE
    TBB::tbb liblzf::liblzf absl::flat_hash_map absl::flat_hash_set
)
target_include_directories(scanclean_core PRIVATE ${NANOFLANN_INCLUDE_DIR} ${FAST_FLOAT_INCLUDE_DIR})
# Whether a multiply and an add may fuse into one rounding is a property of the file
# (server/core/simd.h): the MLS weight and polynomial passes fuse them on purpose where their
# vector path has FMA; every other file, whose vector kernels must give their scalar forms'
# bits, never does (-ffp-contract=off, also GCC's default in ISO C++ mode).
target_compile_options(scanclean_core PRIVATE -ffp-contract=off)
set_source_files_properties(mls_passes.cc TARGET_DIRECTORY scanclean_core
                            PROPERTIES COMPILE_OPTIONS -ffp-contract=fast)
