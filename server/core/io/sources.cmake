# Point file formats (sources relative to server/core).
set(SCANCLEAN_CORE_IO_SOURCES
  io/file_bytes.cc
  io/io_util.cc
  io/point_file.cc
  io/ply.cc
  io/pcd.cc
  io/las.cc
  io/text.cc
)
