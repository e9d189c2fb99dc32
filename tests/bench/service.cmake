# Service: stroke latency editor -> watcher over loopback TCP (200k and 2M points), edits per
# second with 1/4/16 watchers, upload/download throughput of a binary PLY. A plain main that
# prints a table and a summary against the targets (about two minutes).
add_executable(service_bench ${CMAKE_CURRENT_SOURCE_DIR}/service_bench.cc)
target_compile_options(service_bench PRIVATE ${SCANCLEAN_WARNINGS})
target_link_libraries(service_bench PRIVATE
  scanclean_service scanclean_client scanclean_session scanclean_core spdlog::spdlog)
