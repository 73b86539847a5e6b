# insta_dm: a header-only C++17 library (Eigen 3.4, optional OpenMP).
#
#   cmake -S . -B build -G Ninja && cmake --build build -j2 && ctest --test-dir build
#
# Consumers: find_package(insta_dm CONFIG REQUIRED) + target_link_libraries(app insta_dm::insta_dm),
# or add_subdirectory(insta_dm) with the same target name (no install rules, no tests then).
cmake_minimum_required(VERSION 3.16)
project(insta_dm VERSION 0.1.0 LANGUAGES CXX
        DESCRIPTION "Instance-wise depth and motion geometry with analytic derivatives")

# PROJECT_IS_TOP_LEVEL needs CMake 3.21; compute it for older versions too.
if(CMAKE_CURRENT_SOURCE_DIR STREQUAL CMAKE_SOURCE_DIR)
  set(INSTA_DM_IS_TOP_LEVEL ON)
else()
  set(INSTA_DM_IS_TOP_LEVEL OFF)
endif()

option(INSTA_DM_WITH_OPENMP "Parallelise pixel loops with OpenMP (when found)" ON)
option(INSTA_DM_BUILD_TESTS "Build the Catch2 test suite" ${INSTA_DM_IS_TOP_LEVEL})
option(INSTA_DM_BUILD_EXAMPLES "Build examples/*.cpp (needs libpng-dev, libjpeg62-turbo-dev)" OFF)
option(INSTA_DM_BUILD_BENCHMARKS "Build bench/*.cpp (needs libbenchmark-dev)" OFF)
option(INSTA_DM_BUILD_PYTHON "Build the pybind11 bindings (python/; needs pybind11-dev, python3-dev)" OFF)
option(INSTA_DM_WARNINGS_AS_ERRORS "-Werror for this project's own tests, examples, benchmarks" ON)
option(INSTA_DM_INSTALL "Generate install rules" ${INSTA_DM_IS_TOP_LEVEL})
option(INSTA_DM_BUILD_TORCH_EXAMPLES "Build examples/train: the method in LibTorch (libtorch-dev, libcli11-dev)" OFF)
option(INSTA_DM_BUILD_TOOLS "Build the command-line tools in apps/ (libcli11-dev; no LibTorch)" OFF)
# The LibTorch training example lives in examples/train/ (its own CMakeLists.txt, its tests in
# tests/train/), outside the examples/*.cpp glob, so that only it pays LibTorch's compile time.

if(INSTA_DM_IS_TOP_LEVEL AND NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
  set_property(CACHE CMAKE_BUILD_TYPE PROPERTY STRINGS Debug Release RelWithDebInfo MinSizeRel)
endif()

include(GNUInstallDirs)

# ---------------------------------------------------------------------------------------------
# Dependencies
if(NOT TARGET Eigen3::Eigen)
  find_package(Eigen3 3.4 REQUIRED NO_MODULE)
endif()

set(INSTA_DM_USES_OPENMP OFF)
if(INSTA_DM_WITH_OPENMP)
  find_package(OpenMP COMPONENTS CXX)
  if(OpenMP_CXX_FOUND)
    set(INSTA_DM_USES_OPENMP ON)
  else()
    message(WARNING "insta_dm: OpenMP not found, pixel loops run serially")
  endif()
endif()

# ---------------------------------------------------------------------------------------------
# The library: an INTERFACE target, same name in the build tree and the install tree.
add_library(insta_dm INTERFACE)
add_library(insta_dm::insta_dm ALIAS insta_dm)
set_target_properties(insta_dm PROPERTIES EXPORT_NAME insta_dm)
target_compile_features(insta_dm INTERFACE cxx_std_17)
target_include_directories(insta_dm INTERFACE
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(insta_dm INTERFACE Eigen3::Eigen)
if(INSTA_DM_USES_OPENMP)
  target_link_libraries(insta_dm INTERFACE OpenMP::OpenMP_CXX)
else()
  # Serial even if a consumer compiles its own code with -fopenmp.
  target_compile_definitions(insta_dm INTERFACE INSTA_DM_NO_OPENMP)
endif()
message(STATUS "insta_dm ${PROJECT_VERSION}: OpenMP ${INSTA_DM_USES_OPENMP}")

# ---------------------------------------------------------------------------------------------
# Warnings for this project's own code only (never on the exported target).
set(INSTA_DM_WARNING_FLAGS -Wall -Wextra -Wpedantic)
if(INSTA_DM_WARNINGS_AS_ERRORS)
  list(APPEND INSTA_DM_WARNING_FLAGS -Werror)
endif()
function(insta_dm_project_warnings target)
  if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options(${target} PRIVATE ${INSTA_DM_WARNING_FLAGS})
  elseif(MSVC)
    target_compile_options(${target} PRIVATE /W4 $<$<BOOL:${INSTA_DM_WARNINGS_AS_ERRORS}>:/WX>)
  endif()
endfunction()

# ---------------------------------------------------------------------------------------------
# Image files (insta_dm/io/image.hpp, used by io/kitti_vis.hpp, synthetic/dataset.hpp, the tools,
# examples and tests): libpng and libjpeg(-turbo), Debian's libpng-dev and libjpeg62-turbo-dev;
# io/image.hpp says why (not stb). Not part of the exported target: a consumer using the image I/O
# links them itself (find_package(PNG), find_package(JPEG), or pkg-config libpng libjpeg).
find_package(PNG QUIET)
find_package(JPEG QUIET)
# insta_dm_use_image_io(<target> [PUBLIC|PRIVATE|INTERFACE]): links libpng and libjpeg into <target>
# (PRIVATE by default); fails when either is missing.
function(insta_dm_use_image_io target)
  set(scope PRIVATE)
  if(ARGC GREATER 1)
    set(scope ${ARGV1})
  endif()
  if(NOT PNG_FOUND OR NOT JPEG_FOUND)
    message(FATAL_ERROR "${target} reads or writes images (insta_dm/io/image.hpp): it needs libpng and libjpeg "
                        "(apt install libpng-dev libjpeg62-turbo-dev)")
  endif()
  target_link_libraries(${target} ${scope} PNG::PNG JPEG::JPEG)
endfunction()
# Deprecated alias (the image I/O no longer uses stb).
function(insta_dm_use_stb target)
  insta_dm_use_image_io(${target})
endfunction()

if(INSTA_DM_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
  # The short library examples run as tests (example_<name>), so they build with them.
  add_subdirectory(examples/library)
endif()

if(INSTA_DM_BUILD_PYTHON)
  add_subdirectory(python)
endif()

if(INSTA_DM_BUILD_EXAMPLES)
  file(GLOB INSTA_DM_EXAMPLE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/examples/*.cpp)
  foreach(src IN LISTS INSTA_DM_EXAMPLE_SOURCES)
    get_filename_component(name ${src} NAME_WE)
    add_executable(${name} ${src})
    target_link_libraries(${name} PRIVATE insta_dm::insta_dm)
    insta_dm_use_image_io(${name})
    set_target_properties(${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/examples)
    insta_dm_project_warnings(${name})
  endforeach()
endif()

if(INSTA_DM_BUILD_TORCH_EXAMPLES)
  add_subdirectory(examples/train)
endif()
if(INSTA_DM_BUILD_TOOLS OR INSTA_DM_BUILD_TORCH_EXAMPLES)
  add_subdirectory(apps)  # the tools, and apps/train after examples/train
endif()

if(INSTA_DM_BUILD_BENCHMARKS)
  find_package(benchmark REQUIRED)
  file(GLOB INSTA_DM_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench/*.cpp)
  foreach(src IN LISTS INSTA_DM_BENCH_SOURCES)
    get_filename_component(name ${src} NAME_WE)
    add_executable(${name} ${src})
    # benchmark_main only supplies main() when the file has no BENCHMARK_MAIN() of its own.
    target_link_libraries(${name} PRIVATE insta_dm::insta_dm benchmark::benchmark benchmark::benchmark_main)
    set_target_properties(${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bench)
    insta_dm_project_warnings(${name})
  endforeach()
endif()

# ---------------------------------------------------------------------------------------------
# Install: headers, CMake config package, pkg-config file. Header-only, so everything is
# architecture independent and goes under share/.
if(INSTA_DM_INSTALL)
  include(CMakePackageConfigHelpers)
  set(INSTA_DM_CMAKE_INSTALL_DIR "${CMAKE_INSTALL_DATADIR}/cmake/insta_dm"
      CACHE STRING "Where insta_dmConfig.cmake is installed (relative to the prefix)")
  set(INSTA_DM_PKGCONFIG_INSTALL_DIR "${CMAKE_INSTALL_DATADIR}/pkgconfig"
      CACHE STRING "Where insta_dm.pc is installed (relative to the prefix)")

  install(DIRECTORY include/insta_dm DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}
          FILES_MATCHING PATTERN "*.hpp" PATTERN "*.h")
  install(TARGETS insta_dm EXPORT insta_dmTargets)
  install(EXPORT insta_dmTargets NAMESPACE insta_dm:: DESTINATION ${INSTA_DM_CMAKE_INSTALL_DIR})

  configure_package_config_file(cmake/insta_dmConfig.cmake.in
    ${CMAKE_CURRENT_BINARY_DIR}/insta_dmConfig.cmake
    INSTALL_DESTINATION ${INSTA_DM_CMAKE_INSTALL_DIR})
  write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/insta_dmConfigVersion.cmake
    VERSION ${PROJECT_VERSION} COMPATIBILITY SameMajorVersion ARCH_INDEPENDENT)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/insta_dmConfig.cmake
                ${CMAKE_CURRENT_BINARY_DIR}/insta_dmConfigVersion.cmake
          DESTINATION ${INSTA_DM_CMAKE_INSTALL_DIR})

  # The .pc file finds its prefix from its own location (${pcfiledir}), so it stays right
  # under `cmake --install build --prefix elsewhere` and when the tree is moved.
  if(IS_ABSOLUTE "${INSTA_DM_PKGCONFIG_INSTALL_DIR}")
    set(INSTA_DM_PC_PREFIX "${CMAKE_INSTALL_PREFIX}")
  else()
    file(RELATIVE_PATH _rel "/prefix/${INSTA_DM_PKGCONFIG_INSTALL_DIR}" "/prefix")
    string(REGEX REPLACE "/$" "" _rel "${_rel}")
    set(INSTA_DM_PC_PREFIX "\${pcfiledir}/${_rel}")
  endif()
  if(IS_ABSOLUTE "${CMAKE_INSTALL_INCLUDEDIR}")
    set(INSTA_DM_PC_INCLUDEDIR "${CMAKE_INSTALL_INCLUDEDIR}")
  else()
    set(INSTA_DM_PC_INCLUDEDIR "\${prefix}/${CMAKE_INSTALL_INCLUDEDIR}")
  endif()
  if(INSTA_DM_USES_OPENMP)
    set(INSTA_DM_PC_CFLAGS "${OpenMP_CXX_FLAGS}")
    set(INSTA_DM_PC_LIBS "${OpenMP_CXX_FLAGS}")
  else()
    set(INSTA_DM_PC_CFLAGS "-DINSTA_DM_NO_OPENMP")
    set(INSTA_DM_PC_LIBS "")
  endif()
  configure_file(insta_dm.pc.in ${CMAKE_CURRENT_BINARY_DIR}/insta_dm.pc @ONLY)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/insta_dm.pc DESTINATION ${INSTA_DM_PKGCONFIG_INSTALL_DIR})
endif()
