# apps/annotate: the auto-annotation of the paper (§4.2) and its evaluation.
#   insta_dm_annotate            masks + flow -> tracked KITTI-VIS scene + KITTI MOTS text
#   insta_dm_eval_mots           MOTS measures of a prediction against ground truth
#   insta_dm_annotate_benchmark  the two on synthetic scenes with known tracks
# OpenCV (core, imgproc, video; Debian: libopencv-video-dev) is optional: with it the tools can
# compute the flow themselves (DIS). Only dis_flow.cpp sees it.
find_package(OpenCV QUIET COMPONENTS core video)
if(OpenCV_FOUND)
  set(_cv_inc ${OpenCV_INCLUDE_DIRS})
  set(_cv_libs ${OpenCV_LIBS})
else()
  find_path(INSTA_DM_OPENCV_INCLUDE_DIR opencv2/video/tracking.hpp PATH_SUFFIXES opencv4)
  find_library(INSTA_DM_OPENCV_CORE opencv_core)
  find_library(INSTA_DM_OPENCV_VIDEO opencv_video)
  if(INSTA_DM_OPENCV_INCLUDE_DIR AND INSTA_DM_OPENCV_CORE AND INSTA_DM_OPENCV_VIDEO)
    set(_cv_inc ${INSTA_DM_OPENCV_INCLUDE_DIR})
    set(_cv_libs ${INSTA_DM_OPENCV_VIDEO} ${INSTA_DM_OPENCV_CORE})
  endif()
endif()
option(INSTA_DM_ANNOTATE_OPENCV "Use OpenCV's DIS flow in apps/annotate when found" ON)

add_library(insta_dm_annotate_flow STATIC dis_flow.cpp)
target_link_libraries(insta_dm_annotate_flow PUBLIC insta_dm::insta_dm)
insta_dm_project_warnings(insta_dm_annotate_flow)
if(INSTA_DM_ANNOTATE_OPENCV AND _cv_libs)
  message(STATUS "apps/annotate: OpenCV found, DIS optical flow on")
  target_compile_definitions(insta_dm_annotate_flow PRIVATE INSTA_DM_HAVE_OPENCV)
  target_include_directories(insta_dm_annotate_flow SYSTEM PRIVATE ${_cv_inc})
  target_link_libraries(insta_dm_annotate_flow PRIVATE ${_cv_libs})
else()
  message(STATUS "apps/annotate: no OpenCV (libopencv-video-dev), the tools need .flo files")
endif()

insta_dm_add_tool(insta_dm_annotate annotate.cpp)
insta_dm_add_tool(insta_dm_eval_mots eval_mots.cpp)
insta_dm_add_tool(insta_dm_annotate_benchmark benchmark.cpp)
target_link_libraries(insta_dm_annotate PRIVATE insta_dm_annotate_flow)
target_link_libraries(insta_dm_annotate_benchmark PRIVATE insta_dm_annotate_flow)

if(INSTA_DM_BUILD_TESTS)
  add_test(NAME annotate_cli
           COMMAND ${CMAKE_COMMAND} -DANNOTATE=$<TARGET_FILE:insta_dm_annotate> -DEVAL=$<TARGET_FILE:insta_dm_eval_mots>
                   -DBENCH=$<TARGET_FILE:insta_dm_annotate_benchmark> -DWORK=${CMAKE_CURRENT_BINARY_DIR}/cli_test
                   -P ${PROJECT_SOURCE_DIR}/tests/apps/annotate_cli_test.cmake)
  set_tests_properties(annotate_cli PROPERTIES LABELS apps TIMEOUT 300)
endif()
