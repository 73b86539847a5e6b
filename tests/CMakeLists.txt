# The test suite: every tests/test_*.cpp is one Catch2 v2 translation unit, built as its own
# executable and registered with ctest under its file name (test_se3.cpp -> test "test_se3").
# New files are picked up by the glob at the next build (CONFIGURE_DEPENDS); they must also be
# added to the list in tests/meson.build, which the test "meson_test_list_in_sync" checks.
find_package(Catch2 2 REQUIRED)

# ceres/jet.h (dual numbers, used to cross-check hand-derived Jacobians) needs only Eigen: no
# need for the Ceres library, glog or gflags, just its include directory.
find_path(INSTA_DM_CERES_INCLUDE_DIR ceres/jet.h PATH_SUFFIXES include)
if(NOT INSTA_DM_CERES_INCLUDE_DIR)
  message(FATAL_ERROR "tests need <ceres/jet.h> (apt install libceres-dev), or -DINSTA_DM_BUILD_TESTS=OFF")
endif()

# Catch2's main(), compiled once.
add_library(insta_dm_catch_main STATIC catch_main.cpp)
target_link_libraries(insta_dm_catch_main PUBLIC Catch2::Catch2)
target_compile_features(insta_dm_catch_main PUBLIC cxx_std_17)

file(GLOB INSTA_DM_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
list(SORT INSTA_DM_TEST_SOURCES)
# libgomp spins at barriers by default; with ctest -j2 on 2 cores (or any other load) the
# spinning threads starve each other and a 2 s test takes 40 s. Tests check results, not speed.
set(INSTA_DM_TEST_OMP_WAIT_POLICY "passive" CACHE STRING "OMP_WAIT_POLICY for the tests (empty: leave it)")

foreach(src IN LISTS INSTA_DM_TEST_SOURCES)
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE insta_dm::insta_dm insta_dm_catch_main)
  # tests/ for shared test helpers (e.g. a numerical-differentiation header).
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_include_directories(${name} SYSTEM PRIVATE ${INSTA_DM_CERES_INCLUDE_DIR})
  insta_dm_use_image_io(${name})  # image I/O tests (insta_dm/io/image.hpp)
  insta_dm_project_warnings(${name})
  add_test(NAME ${name} COMMAND ${name})
  set_tests_properties(${name} PROPERTIES LABELS unit TIMEOUT 600)
  if(INSTA_DM_TEST_OMP_WAIT_POLICY)
    set_tests_properties(${name} PROPERTIES ENVIRONMENT "OMP_WAIT_POLICY=${INSTA_DM_TEST_OMP_WAIT_POLICY}")
  endif()
endforeach()

# CMake globs, meson lists by hand: keep the two in step.
include(${PROJECT_SOURCE_DIR}/cmake/check_meson_test_list.cmake)
insta_dm_check_meson_test_list(${CMAKE_CURRENT_SOURCE_DIR} WARNING)
add_test(NAME meson_test_list_in_sync
         COMMAND ${CMAKE_COMMAND} -DTESTS_DIR=${CMAKE_CURRENT_SOURCE_DIR}
                 -P ${PROJECT_SOURCE_DIR}/cmake/check_meson_test_list.cmake)
set_tests_properties(meson_test_list_in_sync PROPERTIES LABELS packaging)

# Two consumer projects (find_package and pkg-config) built against a copy of this build tree
# installed into a temporary prefix.
option(INSTA_DM_TEST_CONSUMERS "Test installing and consuming insta_dm (needs bash, make, pkg-config)" ON)
if(INSTA_DM_TEST_CONSUMERS AND INSTA_DM_INSTALL)
  find_program(INSTA_DM_BASH bash)
  if(INSTA_DM_BASH)
    add_test(NAME consumers
             COMMAND ${CMAKE_COMMAND} -E env
                     CMAKE=${CMAKE_COMMAND} CMAKE_GENERATOR=${CMAKE_GENERATOR} CXX=${CMAKE_CXX_COMPILER}
                     ${INSTA_DM_BASH} ${CMAKE_CURRENT_SOURCE_DIR}/consumers/run.sh
                     --build-dir ${PROJECT_BINARY_DIR}
                     --work-dir ${CMAKE_CURRENT_BINARY_DIR}/consumers)
    set_tests_properties(consumers PROPERTIES LABELS packaging TIMEOUT 600)
  endif()
endif()
