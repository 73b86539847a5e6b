# A consumer of an installed insta_dm through its CMake config package:
#   cmake -S . -B build -DCMAKE_PREFIX_PATH=<insta_dm prefix> && cmake --build build && build/consumer
cmake_minimum_required(VERSION 3.16)
project(insta_dm_cmake_consumer LANGUAGES CXX)

find_package(insta_dm 0.1 CONFIG REQUIRED)
message(STATUS "insta_dm ${insta_dm_VERSION} from ${insta_dm_DIR} (OpenMP: ${insta_dm_WITH_OPENMP})")

add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE insta_dm::insta_dm)
