# apps/eval: insta_dm_eval_depth and insta_dm_eval_odometry, command-line front ends of the
# library's evaluation (insta_dm/eval/depth.hpp, insta_dm/eval/odometry.hpp). See README.md.
insta_dm_add_tool(insta_dm_eval_depth eval_depth.cpp)
insta_dm_add_tool(insta_dm_eval_odometry eval_odometry.cpp)

if(INSTA_DM_BUILD_TESTS)
  # Both tools end to end on small files the test writes (tests/apps/eval_cli_test.cmake).
  add_test(NAME eval_cli
           COMMAND ${CMAKE_COMMAND} -DDEPTH=$<TARGET_FILE:insta_dm_eval_depth>
                   -DODOMETRY=$<TARGET_FILE:insta_dm_eval_odometry> -DWORK=${CMAKE_CURRENT_BINARY_DIR}/eval_cli_test
                   -P ${PROJECT_SOURCE_DIR}/tests/apps/eval_cli_test.cmake)
  set_tests_properties(eval_cli PROPERTIES LABELS apps TIMEOUT 120)
endif()
