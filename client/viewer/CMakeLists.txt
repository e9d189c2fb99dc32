# scanclean-viewer: the interactive thin client (GLFW + OpenGL 3.3 core + Dear ImGui) with a
# headless script mode. It talks to a server through client/lib only.
find_package(glfw3 3.3 CONFIG REQUIRED)
find_package(OpenGL REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(IMGUI REQUIRED IMPORTED_TARGET imgui)

# The viewer's logic without the window: camera, script parsing, the private server.
scanclean_library(scanclean_viewer_core
  SOURCES
    brush_control.cc
    call_queue.cc
    camera.cc
    local_server.cc
    outlier_cut.cc
    picking.cc
    script.cc
    tool_form.cc
  PUBLIC
    scanclean_client scanclean_render scanclean_core absl::status absl::statusor
  PRIVATE
    absl::strings absl::str_format
)

add_executable(scanclean-viewer
  brush_overlay.cc
  main.cc
  splat_view.cc
  script_actions.cc
  viewer_app.cc
  viewer_panels.cc
)
target_compile_options(scanclean-viewer PRIVATE ${SCANCLEAN_WARNINGS})
# GL 3.3 core entry points straight from libGL (Mesa and libglvnd export them).
target_compile_definitions(scanclean-viewer PRIVATE GL_GLEXT_PROTOTYPES GLFW_INCLUDE_GLCOREARB)
target_link_libraries(scanclean-viewer PRIVATE
  scanclean_viewer_core glfw OpenGL::GL PkgConfig::IMGUI CLI11::CLI11 ${CMAKE_DL_LIBS}
  Threads::Threads)
