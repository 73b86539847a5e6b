# The same tests as tests/CMakeLists.txt. Meson has no glob: list every tests/test_*.cpp here,
# without the .cpp, one quoted name per line (the CMake test "meson_test_list_in_sync" checks).
insta_dm_tests = [
  'test_camera',
  'test_eval_depth',
  'test_eval_odometry',
  'test_fast_losses',
  'test_flo',
  'test_forward_warp',
  'test_image',
  'test_instance_batch',
  'test_instance_synthesis',
  'test_inverse_warp',
  'test_inverse_warp_independent',
  'test_inverse_warp_paths',
  'test_kitti_raw',
  'test_kitti_vis',
  'test_losses',
  'test_npy',
  'test_objective',
  'test_options',
  'test_reprojection',
  'test_sampling',
  'test_se3',
  'test_ssim',
  'test_synthesis_scenes',
  'test_synthetic',
  'test_tensor',
  'test_tracking',
]

catch2_dep = dependency('catch2', version: '>= 2.0', include_type: 'system')
cpp = meson.get_compiler('cpp')
# ceres/jet.h needs only Eigen: no Ceres library, glog or gflags.
if not cpp.has_header('ceres/jet.h', dependencies: eigen_dep)
  error('tests need <ceres/jet.h> (apt install libceres-dev), or -Dtests=false')
endif

# Image I/O (insta_dm/io/image.hpp): libpng and libjpeg(-turbo); zlib (libpng's own dependency)
# for test_image's hand-built PNG files.
image_io_deps = [dependency('libpng'), dependency('libjpeg'), dependency('zlib')]

catch_main = static_library('insta_dm_catch_main', 'catch_main.cpp', dependencies: catch2_dep)
tests_inc = include_directories('.')

foreach t : insta_dm_tests
  exe = executable(t, t + '.cpp',
    dependencies: [insta_dm_dep, catch2_dep] + image_io_deps,
    link_with: catch_main,
    include_directories: tests_inc,
    override_options: ['warning_level=3', 'werror=true'])
  # Passive OpenMP waits: spinning threads starve each other under parallel tests (see CMake).
  test(t, exe, timeout: 600, env: {'OMP_WAIT_POLICY': 'passive'})
endforeach
