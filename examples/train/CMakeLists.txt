# examples/train: the complete method in a minimal LibTorch training loop (insta_dm_train_minimal):
# the networks (nets), the library's objective as autograd Functions (objective_fn), the training
# step (step) and the loop (main.cpp). The first three form insta_dm_train_core, which the training
# application (apps/train) links too. Added by the top-level CMakeLists.txt when
# INSTA_DM_BUILD_TORCH_EXAMPLES=ON.
#
# Debian 12: apt install libtorch-dev. Debian's libtorch-dev installs TorchConfig.cmake under
# /usr/lib/x86_64-linux-gnu/cmake/Torch, which find_package finds by itself; elsewhere pass
# -DTorch_DIR=.../share/cmake/Torch (or CMAKE_PREFIX_PATH).
find_package(Torch REQUIRED)
message(STATUS "insta_dm: LibTorch ${Torch_VERSION} examples in examples/train and apps/train")

add_library(insta_dm_train_core STATIC nets.cpp ops.cpp objective_fn.cpp step.cpp)
target_link_libraries(insta_dm_train_core PUBLIC insta_dm::insta_dm ${TORCH_LIBRARIES})
target_include_directories(insta_dm_train_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_options(insta_dm_train_core PUBLIC ${TORCH_CXX_FLAGS})
# The main job runs the library's kernels here: the flags their figures need (README.md, "Compiler
# flags for speed"), whatever the build type; PUBLIC, so the training application and its tests get them.
option(INSTA_DM_TRAIN_FAST_FLAGS "Compile the LibTorch training code with -O3 -DNDEBUG" ON)
if(INSTA_DM_TRAIN_FAST_FLAGS AND CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(insta_dm_train_core PUBLIC -O3)
  target_compile_definitions(insta_dm_train_core PUBLIC NDEBUG)
endif()
insta_dm_project_warnings(insta_dm_train_core)

add_executable(insta_dm_train_minimal main.cpp)
target_link_libraries(insta_dm_train_minimal PRIVATE insta_dm_train_core)
set_target_properties(insta_dm_train_minimal PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/examples)
insta_dm_project_warnings(insta_dm_train_minimal)

# What LibTorch settings do for the three networks (bench/torch/bench_networks.cpp, bench/README.md).
if(INSTA_DM_BUILD_BENCHMARKS)
  add_executable(bench_networks ${PROJECT_SOURCE_DIR}/bench/torch/bench_networks.cpp)
  target_link_libraries(bench_networks PRIVATE insta_dm_train_core)
  set_target_properties(bench_networks PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bench)
  insta_dm_project_warnings(bench_networks)
endif()
