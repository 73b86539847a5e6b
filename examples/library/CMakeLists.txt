# examples/library: short programs that call the library (Eigen and std only: no LibTorch, no stb).
# Each checks its own result and exits non-zero when it is wrong; they are built with the tests
# and registered with ctest as example_<name> (examples/library/meson.build does the same).
file(GLOB INSTA_DM_LIBRARY_EXAMPLE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
list(SORT INSTA_DM_LIBRARY_EXAMPLE_SOURCES)
foreach(src IN LISTS INSTA_DM_LIBRARY_EXAMPLE_SOURCES)
  get_filename_component(name ${src} NAME_WE)
  add_executable(example_${name} ${src})
  target_link_libraries(example_${name} PRIVATE insta_dm::insta_dm)
  set_target_properties(example_${name} PROPERTIES OUTPUT_NAME ${name}
                        RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/examples/library)
  insta_dm_project_warnings(example_${name})
  add_test(NAME example_${name} COMMAND example_${name})
  set_tests_properties(example_${name} PROPERTIES LABELS example TIMEOUT 600)
  if(INSTA_DM_TEST_OMP_WAIT_POLICY)
    set_tests_properties(example_${name} PROPERTIES ENVIRONMENT "OMP_WAIT_POLICY=${INSTA_DM_TEST_OMP_WAIT_POLICY}")
  endif()
endforeach()

# CMake globs, meson lists by hand: keep the two in step.
add_test(NAME meson_example_list_in_sync
         COMMAND ${CMAKE_COMMAND} -DEXAMPLES_DIR=${CMAKE_CURRENT_SOURCE_DIR}
                 -P ${PROJECT_SOURCE_DIR}/cmake/check_meson_example_list.cmake)
set_tests_properties(meson_example_list_in_sync PROPERTIES LABELS packaging)
