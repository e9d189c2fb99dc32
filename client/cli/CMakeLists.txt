# The `scanclean` command line: embedded mode over the session layer, plus file-only commands
# (clean, generate, render), and remote mode (--server) over the wire API through client/lib.
# Commands talk to a Backend and print through output.h, so both modes print the same.
# Everything but main() is the library scanclean_cli, which the tests in tests/client/cli link.
scanclean_library(scanclean_cli
  SOURCES
    cli_context.cc
    commands.cc
    edit_commands.cc
    embedded_backend.cc
    file_commands.cc
    local_commands.cc
    output.cc
    progress.cc
    scored_points.cc
    session_commands.cc
    tool_commands.cc
  PUBLIC
    scanclean_session scanclean_tools scanclean_render scanclean_core
    CLI11::CLI11 nlohmann_json::nlohmann_json spdlog::spdlog absl::strings absl::str_format
)
target_compile_definitions(scanclean_cli PRIVATE SCANCLEAN_VERSION="${PROJECT_VERSION}")
# Remote mode needs the gRPC client library, which fuzzing builds leave out.
if(SCANCLEAN_BUILD_FUZZ)
  target_sources(scanclean_cli PRIVATE remote_unavailable.cc)
else()
  target_sources(scanclean_cli PRIVATE remote_backend.cc watch_command.cc backup_writer.cc)
  target_link_libraries(scanclean_cli PUBLIC scanclean_client)
endif()

add_executable(scanclean main.cc)
target_compile_options(scanclean PRIVATE ${SCANCLEAN_WARNINGS})
target_link_libraries(scanclean PRIVATE scanclean_cli)
