# scanclean_tools: one pure function per tool over a read-only PointView, plus the explicit
# registry. No gRPC, protobuf, spdlog, OpenVDB or SQLite here.
scanclean_library(scanclean_tools
  SOURCES
    registry.cc
    scope.cc
    eraser.cc
    normals_tool.cc
    radii_tool.cc
    outliers/outliers.cc
    outliers/options.cc
    outliers/criteria.cc
    outliers/near_scope.cc
    outliers/rows.cc
    outliers/graph.cc
    outliers/scales.cc
    outliers/calibration.cc
    outliers/select.cc
    smoother.cc
    relax.cc
    spray.cc
    fill_holes.cc
  PUBLIC
    scanclean_core scanclean_volume absl::status absl::statusor absl::strings
)
