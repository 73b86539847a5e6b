# python/: the pybind11 extension insta_dm._insta_dm and the Python package insta_dm (numpy
# bindings, insta_dm.torch autograd Functions). Built when INSTA_DM_BUILD_PYTHON is ON:
#
#   cmake -S . -B build -G Ninja -DINSTA_DM_BUILD_PYTHON=ON
#   cmake --build build -j2 --target insta_dm_python
#   PYTHONPATH=build/python /usr/bin/python3 -m pytest -q tests/python
#
# The package is assembled in ${CMAKE_CURRENT_BINARY_DIR}/insta_dm (the .py files are copied there
# at build time, next to the extension), so PYTHONPATH=<build>/python is all a user needs.
# Needs Debian's pybind11-dev and python3-dev (and python3-numpy at run time; python3-torch for
# insta_dm.torch, python3-pytest for the tests).
# (The option INSTA_DM_BUILD_PYTHON, default OFF, is declared in the top-level CMakeLists.txt.)

# Debian's interpreter by default: the `python3` first on PATH may be another one (without numpy
# or torch). Override with -DPython3_EXECUTABLE=...
if(NOT DEFINED Python3_EXECUTABLE AND EXISTS /usr/bin/python3)
  set(Python3_EXECUTABLE /usr/bin/python3 CACHE FILEPATH "Python interpreter the bindings are built for")
endif()
if(NOT DEFINED PYTHON_EXECUTABLE)
  set(PYTHON_EXECUTABLE "${Python3_EXECUTABLE}" CACHE FILEPATH "Python interpreter (pybind11 classic mode)")
endif()
# Found before pybind11, so that pybind11 uses FindPython3 ("new mode") with this interpreter.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 2.6 CONFIG REQUIRED)
message(STATUS "insta_dm: Python bindings for ${Python3_EXECUTABLE} (${Python3_VERSION}), pybind11 ${pybind11_VERSION}")

# One translation unit per concept (they compile in parallel); src/common.hpp is what they share.
# Listed longest to compile first, so that a parallel build does not end waiting on a long one.
set(INSTA_DM_EXTENSION_SOURCES
  src/objective.cpp  # InstanceWiseSynthesis, Objective
  src/training_objective.cpp  # TrainingObjective
  src/synthesis.cpp  # masks, instance-wise reconstruction, InstanceBatch
  src/warp.cpp       # inverse and forward warp
  src/losses.cpp     # SSIM and the loss terms
  src/eval.cpp       # the submodule evaluation: depth metrics, odometry
  src/geometry.cpp   # poses, rotations, intrinsics
  src/options.cpp    # Options, options(), threads
  src/tracking.cpp   # insta_dm.tracking: auto-annotation, RLE, MOTS measures
  src/common.cpp     # messages, numpy arguments -> arrays of the call's dtype
  src/module.cpp)    # PYBIND11_MODULE: calls the bind_* of the others
# NO_EXTRAS: no LTO and no stripping (fast builds on small machines; symbols for debugging).
pybind11_add_module(_insta_dm MODULE NO_EXTRAS ${INSTA_DM_EXTENSION_SOURCES})
target_link_libraries(_insta_dm PRIVATE insta_dm::insta_dm)
# pybind11 and Eigen parsed once for all the translation units, not once each.
if(NOT CMAKE_VERSION VERSION_LESS 3.16)
  target_precompile_headers(_insta_dm PRIVATE <pybind11/numpy.h> <pybind11/pybind11.h> <pybind11/stl.h> <Eigen/Core>)
endif()
set_target_properties(_insta_dm PROPERTIES
  LIBRARY_OUTPUT_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}/insta_dm
  CXX_VISIBILITY_PRESET hidden
  VISIBILITY_INLINES_HIDDEN ON)
if(COMMAND insta_dm_project_warnings)
  insta_dm_project_warnings(_insta_dm)
endif()

# The pure-Python part of the package, copied next to the extension whenever it changes.
set(INSTA_DM_PYTHON_SOURCES __init__.py torch.py)
set(INSTA_DM_PYTHON_OUTPUTS)
foreach(f IN LISTS INSTA_DM_PYTHON_SOURCES)
  set(src ${CMAKE_CURRENT_SOURCE_DIR}/insta_dm/${f})
  set(dst ${CMAKE_CURRENT_BINARY_DIR}/insta_dm/${f})
  add_custom_command(OUTPUT ${dst} COMMAND ${CMAKE_COMMAND} -E copy_if_different ${src} ${dst}
                     DEPENDS ${src} COMMENT "insta_dm: python/insta_dm/${f}" VERBATIM)
  list(APPEND INSTA_DM_PYTHON_OUTPUTS ${dst})
endforeach()
add_custom_target(insta_dm_python_package ALL DEPENDS ${INSTA_DM_PYTHON_OUTPUTS})
# One target that builds everything `import insta_dm` needs.
add_custom_target(insta_dm_python DEPENDS _insta_dm insta_dm_python_package)

set(INSTA_DM_PYTHONPATH ${CMAKE_CURRENT_BINARY_DIR} CACHE INTERNAL "PYTHONPATH of the built package")

# The parity suite under ctest too (label "python"), when pytest is there.
if(INSTA_DM_BUILD_TESTS)
  execute_process(COMMAND ${Python3_EXECUTABLE} -c "import pytest, numpy, torch"
                  RESULT_VARIABLE _insta_dm_pytest_missing OUTPUT_QUIET ERROR_QUIET)
  if(_insta_dm_pytest_missing EQUAL 0)
    add_test(NAME python_parity
             COMMAND ${CMAKE_COMMAND} -E env PYTHONPATH=${CMAKE_CURRENT_BINARY_DIR} PYTHONDONTWRITEBYTECODE=1
                     ${Python3_EXECUTABLE} -m pytest -q -p no:cacheprovider ${PROJECT_SOURCE_DIR}/tests/python)
    set_tests_properties(python_parity PROPERTIES LABELS python TIMEOUT 1200)
  else()
    message(STATUS "insta_dm: pytest, numpy or torch missing for ${Python3_EXECUTABLE}: no python_parity test")
  endif()
endif()
