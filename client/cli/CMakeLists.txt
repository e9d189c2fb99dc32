# The `scanclean` command line: embedded mode over the session layer, plus file-only commands
# (clean, generate, render), and remote mode (--server) over the wire API through client/lib.
# Commands talk to a Backend and print through output.h, so both modes print the same.
add_executable(scanclean
  main.cc
  commands.cc
  embedded_backend.cc
  local_commands.cc
  output.cc
  progress.cc
  scored_points.cc
)
# Remote mode needs the gRPC client library, which fuzzing builds leave out.
if(SCANCLEAN_BUILD_FUZZ)
  target_sources(scanclean PRIVATE remote_unavailable.cc)
else()
  target_sources(scanclean PRIVATE remote_backend.cc watch_command.cc)
  target_link_libraries(scanclean PRIVATE scanclean_client)
endif()
target_compile_options(scanclean PRIVATE ${SCANCLEAN_WARNINGS})
target_link_libraries(scanclean PRIVATE
  scanclean_session scanclean_tools scanclean_render scanclean_core
  CLI11::CLI11 nlohmann_json::nlohmann_json spdlog::spdlog
  absl::strings absl::str_format)
