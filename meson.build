# insta_dm: header-only C++17 library (Eigen 3.4, optional OpenMP), the same tree as CMakeLists.txt.
#
#   meson setup build-meson && meson test -C build-meson
#
# As a subproject: insta_dm_dep = dependency('insta_dm')  (or subproject('insta_dm').get_variable('insta_dm_dep'))
project('insta_dm', 'cpp',
  version: '0.1.0',
  license: 'MIT',
  meson_version: '>= 0.60.0',
  default_options: ['cpp_std=c++17', 'buildtype=release', 'b_ndebug=if-release'])

eigen_dep = dependency('eigen3', version: '>= 3.4', include_type: 'system')
openmp_dep = dependency('openmp', language: 'cpp', required: get_option('openmp'))

insta_dm_compile_args = []
insta_dm_deps = [eigen_dep]
if openmp_dep.found()
  insta_dm_deps += openmp_dep
else
  # Serial even if a consumer compiles its own code with -fopenmp (as the CMake target does).
  insta_dm_compile_args += '-DINSTA_DM_NO_OPENMP'
endif

insta_dm_dep = declare_dependency(
  include_directories: include_directories('include'),
  dependencies: insta_dm_deps,
  compile_args: insta_dm_compile_args,
  version: meson.project_version())
meson.override_dependency('insta_dm', insta_dm_dep)

if not meson.is_subproject()
  install_subdir('include/insta_dm', install_dir: get_option('includedir'))
  openmp_flags = openmp_dep.found() ? ['-fopenmp'] : []
  import('pkgconfig').generate(
    name: 'insta_dm',
    description: 'Instance-wise depth and motion geometry with analytic derivatives (header-only C++17)',
    version: meson.project_version(),
    requires: ['eigen3 >= 3.4'],
    extra_cflags: openmp_flags + insta_dm_compile_args,
    libraries: openmp_flags,
    install_dir: get_option('datadir') / 'pkgconfig')
endif

if get_option('tests') and not meson.is_subproject()
  subdir('tests')
  subdir('examples/library')  # the short library examples run as tests
endif

summary({'OpenMP': openmp_dep.found(), 'tests': get_option('tests') and not meson.is_subproject()})
