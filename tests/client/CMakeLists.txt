# The clients (client/): the client library with its replica, the renderer, the command line.
if(NOT SCANCLEAN_BUILD_FUZZ)
  add_subdirectory(lib)
endif()
add_subdirectory(render)
add_subdirectory(cli)
