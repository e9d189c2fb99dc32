# Hole filling (paper §5.7) on surfaces with known geometry and on real scans, against PCL's
# MovingLeastSquares with VOXEL_GRID_DILATION and Open3D's Poisson reconstruction (a plain
# program printing markdown tables; driver: scripts/eval-fill.sh). PCL is optional: without it
# the PCL rows are skipped; its headers are SYSTEM includes that only fill_eval_pcl.cc sees.
add_executable(fill_eval ${CMAKE_CURRENT_SOURCE_DIR}/fill_eval.cc)
target_compile_options(fill_eval PRIVATE ${SCANCLEAN_WARNINGS})
target_link_libraries(fill_eval PRIVATE
  eval_family scanclean_render scanclean_tools scanclean_core absl::strings absl::str_format nlohmann_json::nlohmann_json TBB::tbb)
find_package(PCL QUIET COMPONENTS common kdtree search)
if(PCL_FOUND)
  find_library(SCANCLEAN_FILL_PCL_SURFACE_LIBRARY pcl_surface HINTS ${PCL_LIBRARY_DIRS})
endif()
if(PCL_FOUND AND SCANCLEAN_FILL_PCL_SURFACE_LIBRARY)
  add_library(fill_eval_pcl STATIC ${CMAKE_CURRENT_SOURCE_DIR}/fill_eval_pcl.cc)
  target_include_directories(fill_eval_pcl PRIVATE ${PROJECT_SOURCE_DIR})
  target_include_directories(fill_eval_pcl SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
  target_compile_definitions(fill_eval_pcl PRIVATE ${PCL_DEFINITIONS})
  set(_fill_eval_pcl_flags ${SCANCLEAN_WARNINGS})
  list(REMOVE_ITEM _fill_eval_pcl_flags -Wpedantic)
  target_compile_options(fill_eval_pcl PRIVATE ${_fill_eval_pcl_flags})
  target_link_libraries(fill_eval_pcl PRIVATE Eigen3::Eigen ${SCANCLEAN_FILL_PCL_SURFACE_LIBRARY}
    ${PCL_LIBRARIES})
  target_link_libraries(fill_eval PRIVATE fill_eval_pcl)
  message(STATUS "fill_eval: with PCL ${PCL_VERSION}")
else()
  target_sources(fill_eval PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/fill_eval_nopcl.cc)
  message(STATUS "fill_eval: PCL not found, PCL rows skipped")
endif()
