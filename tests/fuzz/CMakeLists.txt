# tests/fuzz: libFuzzer targets, one per tests/fuzz/fuzz_*.cpp (a glob: drop a new fuzz_<name>.cpp
# here, with its seeds in corpus/<name>/, and it is built and run without editing this file).
# A project of its own, built with clang (tests/fuzz/run.sh does all of it; README.md):
#   cmake -S tests/fuzz -B build-fuzz -G Ninja -DCMAKE_CXX_COMPILER=clang++ && ninja -C build-fuzz
cmake_minimum_required(VERSION 3.16)
project(insta_dm_fuzz LANGUAGES CXX)

if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "tests/fuzz needs clang (libFuzzer): -DCMAKE_CXX_COMPILER=clang++")
endif()
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "" FORCE)
endif()
get_filename_component(INSTA_DM_ROOT ${CMAKE_CURRENT_SOURCE_DIR}/../.. ABSOLUTE)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(PNG REQUIRED)
find_package(JPEG REQUIRED)
# OpenMP off: the fuzzers run one input at a time and libFuzzer wants one thread.
set(INSTA_DM_FUZZ_FLAGS -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g)

file(GLOB INSTA_DM_FUZZ_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/fuzz_*.cpp)
list(SORT INSTA_DM_FUZZ_SOURCES)
foreach(src IN LISTS INSTA_DM_FUZZ_SOURCES)
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_compile_features(${name} PRIVATE cxx_std_17)
  target_include_directories(${name} PRIVATE ${INSTA_DM_ROOT}/include ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(${name} PRIVATE INSTA_DM_NO_OPENMP)
  target_compile_options(${name} PRIVATE ${INSTA_DM_FUZZ_FLAGS} -O1 -Wall -Wextra)
  target_link_options(${name} PRIVATE ${INSTA_DM_FUZZ_FLAGS})
  # Every target may read images (kitti_vis.hpp includes image.hpp): link the image libraries.
  target_link_libraries(${name} PRIVATE Eigen3::Eigen PNG::PNG JPEG::JPEG)
endforeach()
