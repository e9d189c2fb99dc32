# MLS tools on surfaces with known geometry (paper §4.2-4.3, §5.4-5.6): smoother accuracy and
# speed against PCL's MovingLeastSquares and CGAL's jet smoothing, relaxation and spray-can
# quality. A plain program printing markdown tables (driver: scripts/eval-mls.sh).
# Both peers are optional. Each lives in its own small library, the only code that sees the
# peer's headers (as SYSTEM includes), compiled with its own flags (no -Wpedantic: the peers'
# headers are not pedantic-clean); without a peer its rows read "n/a".
add_executable(mls_eval
  ${CMAKE_CURRENT_SOURCE_DIR}/mls_eval.cc
  ${CMAKE_CURRENT_SOURCE_DIR}/mls_eval_peer_stubs.cc)
target_compile_options(mls_eval PRIVATE ${SCANCLEAN_WARNINGS})
target_link_libraries(mls_eval PRIVATE eval_family scanclean_tools scanclean_core TBB::tbb)
set(_mls_eval_peer_flags ${SCANCLEAN_WARNINGS})
list(REMOVE_ITEM _mls_eval_peer_flags -Wpedantic)

# PCL's `surface` component drags in VTK, whose TBB lookup clashes with the TBB targets this
# project already has; MovingLeastSquares needs neither VTK nor its headers, so the library is
# found by hand next to the components that are looked up normally.
find_package(PCL QUIET COMPONENTS common kdtree search)
if(PCL_FOUND)
  find_library(SCANCLEAN_PCL_SURFACE_LIBRARY pcl_surface HINTS ${PCL_LIBRARY_DIRS})
endif()
if(PCL_FOUND AND SCANCLEAN_PCL_SURFACE_LIBRARY)
  add_library(mls_eval_pcl STATIC ${CMAKE_CURRENT_SOURCE_DIR}/mls_eval_pcl.cc)
  target_include_directories(mls_eval_pcl PRIVATE ${PROJECT_SOURCE_DIR})
  target_include_directories(mls_eval_pcl SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
  target_compile_definitions(mls_eval_pcl PRIVATE ${PCL_DEFINITIONS})
  target_compile_options(mls_eval_pcl PRIVATE ${_mls_eval_peer_flags})
  target_link_libraries(mls_eval_pcl PRIVATE Eigen3::Eigen ${SCANCLEAN_PCL_SURFACE_LIBRARY}
    ${PCL_LIBRARIES})
  target_link_libraries(mls_eval PRIVATE mls_eval_pcl)
  target_compile_definitions(mls_eval PRIVATE SCANCLEAN_HAVE_PCL)
  message(STATUS "mls_eval: with PCL ${PCL_VERSION}")
else()
  message(STATUS "mls_eval: PCL not found, PCL rows skipped")
endif()

find_package(CGAL QUIET)
if(CGAL_FOUND)
  add_library(mls_eval_cgal STATIC ${CMAKE_CURRENT_SOURCE_DIR}/mls_eval_cgal.cc)
  target_include_directories(mls_eval_cgal PRIVATE ${PROJECT_SOURCE_DIR})
  # Jet fitting needs CGAL's Eigen support, Parallel_tag its TBB support.
  target_compile_definitions(mls_eval_cgal PRIVATE CGAL_EIGEN3_ENABLED CGAL_LINKED_WITH_TBB
    NOMINMAX)
  target_compile_options(mls_eval_cgal PRIVATE ${_mls_eval_peer_flags})
  target_link_libraries(mls_eval_cgal PRIVATE CGAL::CGAL Eigen3::Eigen TBB::tbb)
  target_link_libraries(mls_eval PRIVATE mls_eval_cgal)
  target_compile_definitions(mls_eval PRIVATE SCANCLEAN_HAVE_CGAL)
  message(STATUS "mls_eval: with CGAL ${CGAL_VERSION}")
else()
  message(STATUS "mls_eval: CGAL not found, CGAL rows skipped")
endif()
