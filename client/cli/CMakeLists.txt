# The `scanclean` command line: embedded mode over the session layer, plus file-only commands
# (clean, generate, render). Commands talk to a Backend and print through output.h, so a
# remote backend can reuse them.
add_executable(scanclean
  main.cc
  commands.cc
  embedded_backend.cc
  local_commands.cc
  output.cc
  progress.cc
)
target_compile_options(scanclean PRIVATE ${SCANCLEAN_WARNINGS})
target_link_libraries(scanclean PRIVATE
  scanclean_session scanclean_tools scanclean_render scanclean_core
  CLI11::CLI11 nlohmann_json::nlohmann_json spdlog::spdlog
  absl::strings absl::str_format)
