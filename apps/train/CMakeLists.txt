# apps/train: the training application (insta_dm_train: train, eval, infer, ablation, generate)
# around examples/train's training step, and the tests of both (tests/train/). Added by the
# top-level CMakeLists.txt after examples/train when INSTA_DM_BUILD_TORCH_EXAMPLES=ON.
#
# Debian 12: apt install libtorch-dev libcli11-dev libpng-dev libjpeg62-turbo-dev catch2.
#
# Translation units: LibTorch headers cost ~30-60 s per TU, so only examples/train's core and
# trainer.cpp include them. main.cpp, data.cpp and the tests see only the LibTorch-free api.hpp /
# data.hpp / metrics.hpp, except tests/train/ops_test.cpp, which tests the autograd Functions.
find_package(Torch REQUIRED)  # its imported targets are visible per directory
find_package(CLI11 CONFIG REQUIRED)

# Data, association, augmentation, metrics: no LibTorch (also what the loader and metrics tests link).
add_library(insta_dm_train_data STATIC data.cpp)
target_link_libraries(insta_dm_train_data PUBLIC insta_dm::insta_dm)
target_include_directories(insta_dm_train_data PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
# Image I/O (libpng, libjpeg), PUBLIC: every program on the data library reads images.
insta_dm_use_image_io(insta_dm_train_data PUBLIC)
insta_dm_project_warnings(insta_dm_train_data)

# The training loop, checkpoints, evaluation, inference, ablation, around insta_dm_train_core.
add_library(insta_dm_train_lib STATIC trainer.cpp distributed.cpp)
target_link_libraries(insta_dm_train_lib PUBLIC insta_dm_train_data PRIVATE insta_dm_train_core)
# Data-parallel training (distributed.cpp): c10d's ProcessGroupGloo is in libtorch_cpu, its header
# needs Gloo's (Debian: libgloo-dev). Without them, --world-size > 1 is an error saying so.
find_path(INSTA_DM_GLOO_INCLUDE_DIR gloo/context.h)
if(INSTA_DM_GLOO_INCLUDE_DIR)
  set_source_files_properties(distributed.cpp PROPERTIES COMPILE_DEFINITIONS "USE_C10D_GLOO;INSTA_DM_HAVE_GLOO")
  target_include_directories(insta_dm_train_lib PRIVATE ${INSTA_DM_GLOO_INCLUDE_DIR})
else()
  message(WARNING "gloo/context.h not found (Debian: apt install libgloo-dev): insta_dm_train is built without "
                  "data-parallel training")
endif()
insta_dm_project_warnings(insta_dm_train_lib)

add_executable(insta_dm_train main.cpp)
target_link_libraries(insta_dm_train PRIVATE insta_dm_train_lib CLI11::CLI11)
set_target_properties(insta_dm_train PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/apps)
insta_dm_project_warnings(insta_dm_train)

# ---------------------------------------------------------------------------------------------
# Tests (tests/train/): registered with CTest when the top-level project builds tests.
option(INSTA_DM_BUILD_TORCH_TESTS "Build and register the tests of examples/train and apps/train" ON)
if(INSTA_DM_BUILD_TORCH_TESTS)
  enable_testing()
  find_package(Catch2 2 REQUIRED)
  set(_tests ${PROJECT_SOURCE_DIR}/tests/train)
  if(TARGET insta_dm_catch_main)
    set(_catch_main insta_dm_catch_main)
  else()
    add_library(insta_dm_train_catch_main STATIC ${PROJECT_SOURCE_DIR}/tests/catch_main.cpp)
    target_link_libraries(insta_dm_train_catch_main PUBLIC Catch2::Catch2)
    target_compile_features(insta_dm_train_catch_main PUBLIC cxx_std_17)
    set(_catch_main insta_dm_train_catch_main)
  endif()

  # Loader and metrics: LibTorch-free, quick to build.
  add_executable(insta_dm_train_data_tests ${_tests}/loader_test.cpp ${_tests}/metrics_test.cpp)
  target_link_libraries(insta_dm_train_data_tests PRIVATE insta_dm_train_data ${_catch_main})
  insta_dm_project_warnings(insta_dm_train_data_tests)
  add_test(NAME train_loader COMMAND insta_dm_train_data_tests "[loader]")
  add_test(NAME train_metrics COMMAND insta_dm_train_data_tests "[metrics]")

  # Smoke test: a few steps at a tiny size; loss decreases, checkpoints round-trip, resume is exact.
  add_executable(insta_dm_train_smoke_test ${_tests}/smoke_test.cpp)
  target_link_libraries(insta_dm_train_smoke_test PRIVATE insta_dm_train_lib ${_catch_main})
  insta_dm_project_warnings(insta_dm_train_smoke_test)
  add_test(NAME train_smoke COMMAND insta_dm_train_smoke_test)
  # The autograd Functions (examples/train: objective_fn, ops): gradients against central
  # differences and the library's backward. The one test TU that pays LibTorch's compile time.
  add_executable(insta_dm_train_ops_test ${_tests}/ops_test.cpp)
  target_link_libraries(insta_dm_train_ops_test PRIVATE insta_dm_train_core ${_catch_main})
  insta_dm_project_warnings(insta_dm_train_ops_test)
  add_test(NAME train_ops COMMAND insta_dm_train_ops_test "[ops]")
  # The command line end to end (a tiny run, eval, infer, and bad input).
  # The minimal loop (examples/train/main.cpp) runs end to end.
  add_test(NAME train_minimal COMMAND insta_dm_train_minimal 3 2 64 32)
  add_test(NAME train_cli
           COMMAND ${CMAKE_COMMAND} -DTRAIN=$<TARGET_FILE:insta_dm_train> -DWORK=${CMAKE_CURRENT_BINARY_DIR}/cli_test
                   -P ${_tests}/cli_test.cmake)
  # Killed with SIGKILL at random moments and resumed: the same log, evaluation and weights as an
  # uninterrupted run; a truncated checkpoint is refused naming the file.
  add_test(NAME train_kill_resume
           COMMAND bash ${_tests}/kill_resume_test.sh $<TARGET_FILE:insta_dm_train> ${CMAKE_CURRENT_BINARY_DIR}/kill_resume_test)
  # Data-parallel training on loopback (tests/train/ddp_test.sh): 2 x 2 = 1 x 4, faults named,
  # bad configurations, resume with another world size. Needs Gloo (libgloo-dev).
  if(INSTA_DM_GLOO_INCLUDE_DIR)
    foreach(_mode equivalence faults config resume)
      add_test(NAME train_ddp_${_mode}
               COMMAND bash ${_tests}/ddp_test.sh ${_mode} $<TARGET_FILE:insta_dm_train> ${CMAKE_CURRENT_BINARY_DIR}/ddp_test
                       ${PROJECT_SOURCE_DIR}/scripts/launch_local.sh)
      set_tests_properties(train_ddp_${_mode} PROPERTIES LABELS train TIMEOUT 300 RUN_SERIAL TRUE
                           ENVIRONMENT "OMP_WAIT_POLICY=PASSIVE")
    endforeach()
  endif()
  set_tests_properties(train_loader train_metrics PROPERTIES LABELS train TIMEOUT 300)
  set_tests_properties(train_ops PROPERTIES LABELS train TIMEOUT 300 ENVIRONMENT "OMP_WAIT_POLICY=PASSIVE")
  # Two threads each, run one at a time; passive OpenMP waiting, since CI shares its cores.
  set_tests_properties(train_smoke train_cli train_minimal train_kill_resume PROPERTIES LABELS train TIMEOUT 600 RUN_SERIAL TRUE
                       ENVIRONMENT "OMP_WAIT_POLICY=PASSIVE")
endif()
