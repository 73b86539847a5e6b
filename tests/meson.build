# The same tests as tests/CMakeLists.txt. Meson has no glob: list every tests/test_*.cpp here,
# without the .cpp, one quoted name per line (the CMake test "meson_test_list_in_sync" checks).
insta_dm_tests = [
  'test_se3',
]

catch2_dep = dependency('catch2', version: '>= 2.0', include_type: 'system')
cpp = meson.get_compiler('cpp')
# ceres/jet.h needs only Eigen: no Ceres library, glog or gflags.
if not cpp.has_header('ceres/jet.h', dependencies: eigen_dep)
  error('tests need <ceres/jet.h> (apt install libceres-dev), or -Dtests=false')
endif

catch_main = static_library('insta_dm_catch_main', 'catch_main.cpp', dependencies: catch2_dep)
tests_inc = include_directories('.')

foreach t : insta_dm_tests
  exe = executable(t, t + '.cpp',
    dependencies: [insta_dm_dep, catch2_dep],
    link_with: catch_main,
    include_directories: tests_inc,
    override_options: ['warning_level=3', 'werror=true'])
  test(t, exe, timeout: 600)
endforeach
