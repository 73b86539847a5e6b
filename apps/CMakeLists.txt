# apps/: the command-line tools (INSTA_DM_BUILD_TOOLS; CLI11, no LibTorch), one folder each, and
# the LibTorch training application apps/train (INSTA_DM_BUILD_TORCH_EXAMPLES).
# Every program is built to ${CMAKE_BINARY_DIR}/apps/.
if(INSTA_DM_BUILD_TOOLS)
  find_package(CLI11 CONFIG REQUIRED)
  # insta_dm_add_tool(<name> <sources>...): a command-line tool on the library and CLI11, with the
  # image I/O libraries and this project's warnings.
  function(insta_dm_add_tool name)
    add_executable(${name} ${ARGN})
    target_link_libraries(${name} PRIVATE insta_dm::insta_dm CLI11::CLI11)
    insta_dm_use_image_io(${name})
    set_target_properties(${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/apps)
    insta_dm_project_warnings(${name})
  endfunction()
  # Each tool's folder registers its own tests (tests/apps/) when INSTA_DM_BUILD_TESTS is on.
  add_subdirectory(eval)
  add_subdirectory(prepare)
  add_subdirectory(annotate)
endif()

if(INSTA_DM_BUILD_TORCH_EXAMPLES)
  add_subdirectory(train)
endif()
