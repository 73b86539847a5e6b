# The short library examples (README.md here), built with the tests and run by `meson test` as
# example_<name>. Meson has no glob: list every examples/library/*.cpp here, without the .cpp, one
# quoted name per line (the CMake test "meson_example_list_in_sync" checks).
insta_dm_library_examples = [
  'gauss_newton_pose',
  'instance_synthesis',
  'inverse_warp',
]

foreach e : insta_dm_library_examples
  exe = executable(e, e + '.cpp',
    dependencies: insta_dm_dep,
    override_options: ['warning_level=3', 'werror=true'])
  test('example_' + e, exe, timeout: 600, env: {'OMP_WAIT_POLICY': 'passive'})
endforeach
