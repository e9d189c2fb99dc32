# Outlier-removal evaluation against PCL and Open3D (a plain program printing markdown tables;
# driver: scripts/eval-outliers.sh). PCL is optional: without it the PCL rows are skipped and
# the build stays free of PCL. Its headers are SYSTEM includes and only outlier_eval_pcl.cc
# sees them, compiled with its own flags (PCL's definitions, no -Wpedantic).
find_package(PCL QUIET COMPONENTS common kdtree search filters)
add_executable(outlier_eval ${CMAKE_CURRENT_SOURCE_DIR}/outlier_eval.cc)
target_compile_options(outlier_eval PRIVATE ${SCANCLEAN_WARNINGS})
target_compile_definitions(outlier_eval PRIVATE
  SCANCLEAN_OUTLIER_EVAL_SCRIPT="${CMAKE_CURRENT_SOURCE_DIR}/outlier_eval_open3d.py")
target_link_libraries(outlier_eval PRIVATE
  eval_family scanclean_tools scanclean_core absl::strings absl::str_format nlohmann_json::nlohmann_json TBB::tbb)
if(PCL_FOUND)
  add_library(outlier_eval_pcl STATIC ${CMAKE_CURRENT_SOURCE_DIR}/outlier_eval_pcl.cc)
  target_include_directories(outlier_eval_pcl PRIVATE ${PROJECT_SOURCE_DIR})
  target_include_directories(outlier_eval_pcl SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
  target_compile_definitions(outlier_eval_pcl PRIVATE ${PCL_DEFINITIONS})
  set(_outlier_eval_pcl_flags ${SCANCLEAN_WARNINGS})
  list(REMOVE_ITEM _outlier_eval_pcl_flags -Wpedantic)
  target_compile_options(outlier_eval_pcl PRIVATE ${_outlier_eval_pcl_flags})
  target_link_libraries(outlier_eval_pcl PRIVATE ${PCL_LIBRARIES})
  target_link_libraries(outlier_eval PRIVATE outlier_eval_pcl)
  message(STATUS "outlier_eval: with PCL ${PCL_VERSION}")
else()
  target_sources(outlier_eval PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/outlier_eval_nopcl.cc)
  message(STATUS "outlier_eval: PCL not found, PCL rows skipped")
endif()
