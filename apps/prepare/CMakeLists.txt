# apps/prepare: insta_dm_prepare (KITTI raw, KITTI ground-truth depth, Cityscapes, and the synthetic
# scenes as a KITTI raw tree), and its command-line test (tests/apps/prepare_cli_test.cmake).
insta_dm_add_tool(insta_dm_prepare main.cpp)

if(INSTA_DM_BUILD_TESTS)
  # With the examples built, the test also checks that preparing the synthetic KITTI raw tree gives
  # insta_dm_synth's images and cam.txt.
  set(_synth "")
  if(TARGET insta_dm_synth)
    set(_synth $<TARGET_FILE:insta_dm_synth>)
  endif()
  add_test(NAME prepare_cli
           COMMAND ${CMAKE_COMMAND} -DPREPARE=$<TARGET_FILE:insta_dm_prepare> "-DSYNTH=${_synth}"
                   -DWORK=${CMAKE_CURRENT_BINARY_DIR}/prepare_cli_test -P ${PROJECT_SOURCE_DIR}/tests/apps/prepare_cli_test.cmake)
  set_tests_properties(prepare_cli PROPERTIES LABELS tools TIMEOUT 300 ENVIRONMENT "OMP_WAIT_POLICY=PASSIVE")
endif()
