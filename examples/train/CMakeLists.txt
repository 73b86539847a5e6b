# examples/train: the complete method in a minimal LibTorch training loop (insta_dm_train) and its
# tests (tests/train/). Added by the top-level CMakeLists.txt when INSTA_DM_BUILD_TORCH_EXAMPLES=ON.
#
# Debian 12: apt install libtorch-dev libcli11-dev libstb-dev catch2. Debian's libtorch-dev
# installs TorchConfig.cmake under /usr/lib/x86_64-linux-gnu/cmake/Torch, which find_package finds
# by itself; elsewhere pass -DTorch_DIR=.../share/cmake/Torch (or CMAKE_PREFIX_PATH).
#
# Translation units: LibTorch headers cost ~30-60 s per TU, so only nets.cpp, ops.cpp and
# trainer.cpp include them (the static library insta_dm_train_lib). main.cpp, data.cpp and the tests
# see only the LibTorch-free api.hpp / data.hpp / metrics.hpp, except tests/train/ops_test.cpp, which
# tests the autograd functions of ops.hpp.
find_package(Torch REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
find_path(INSTA_DM_TRAIN_STB_INCLUDE_DIR stb/stb_image_write.h)
if(NOT INSTA_DM_TRAIN_STB_INCLUDE_DIR)
  message(FATAL_ERROR "INSTA_DM_BUILD_TORCH_EXAMPLES: <stb/stb_image_write.h> not found (apt install libstb-dev)")
endif()
message(STATUS "insta_dm: LibTorch ${Torch_VERSION} examples in examples/train")

# Data, association, augmentation, metrics: no LibTorch (also what the loader and metrics tests link).
add_library(insta_dm_train_data STATIC data.cpp)
target_link_libraries(insta_dm_train_data PUBLIC insta_dm::insta_dm)
target_include_directories(insta_dm_train_data PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_include_directories(insta_dm_train_data SYSTEM PUBLIC ${INSTA_DM_TRAIN_STB_INCLUDE_DIR})
insta_dm_project_warnings(insta_dm_train_data)

# Networks, autograd functions, the training loop, evaluation, inference, ablation.
add_library(insta_dm_train_lib STATIC nets.cpp ops.cpp trainer.cpp)
target_link_libraries(insta_dm_train_lib PUBLIC insta_dm_train_data PRIVATE ${TORCH_LIBRARIES})
target_compile_options(insta_dm_train_lib PRIVATE ${TORCH_CXX_FLAGS})
insta_dm_project_warnings(insta_dm_train_lib)

add_executable(insta_dm_train main.cpp)
target_link_libraries(insta_dm_train PRIVATE insta_dm_train_lib CLI11::CLI11)
set_target_properties(insta_dm_train PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/examples)
insta_dm_project_warnings(insta_dm_train)

# ---------------------------------------------------------------------------------------------
# Tests (tests/train/): registered with CTest when the top-level project builds tests.
option(INSTA_DM_BUILD_TORCH_TESTS "Build and register the tests of examples/train" ON)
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
  # The autograd wrappers (ops.cpp): gradients against central differences and the library's
  # backward. Includes ops.hpp, so it is the one test TU that pays LibTorch's compile time.
  add_executable(insta_dm_train_ops_test ${_tests}/ops_test.cpp)
  target_link_libraries(insta_dm_train_ops_test PRIVATE insta_dm_train_lib ${TORCH_LIBRARIES} ${_catch_main})
  target_compile_options(insta_dm_train_ops_test PRIVATE ${TORCH_CXX_FLAGS})
  insta_dm_project_warnings(insta_dm_train_ops_test)
  add_test(NAME train_ops COMMAND insta_dm_train_ops_test "[ops]")
  # The command line end to end (a tiny run, eval, infer, and bad input).
  add_test(NAME train_cli
           COMMAND ${CMAKE_COMMAND} -DTRAIN=$<TARGET_FILE:insta_dm_train> -DWORK=${CMAKE_CURRENT_BINARY_DIR}/cli_test
                   -P ${_tests}/cli_test.cmake)
  set_tests_properties(train_loader train_metrics PROPERTIES LABELS train TIMEOUT 300)
  set_tests_properties(train_ops PROPERTIES LABELS train TIMEOUT 300 ENVIRONMENT "OMP_WAIT_POLICY=PASSIVE")
  # Two threads each, run one at a time; passive OpenMP waiting, since CI shares its cores.
  set_tests_properties(train_smoke train_cli PROPERTIES LABELS train TIMEOUT 600 RUN_SERIAL TRUE
                       ENVIRONMENT "OMP_WAIT_POLICY=PASSIVE")
endif()
