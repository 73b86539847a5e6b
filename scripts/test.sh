#!/usr/bin/env bash
# Runs the whole test suite from a fresh Debian 12 machine or an existing checkout:
#   1. installs the Debian packages it needs (skipped when all are present),
#   2. CMake (Ninja) configure + build of tests, examples and benchmarks in build/,
#   3. ctest: the Catch2 tests, the meson-list check, and the two consumer projects built against
#      an installed copy in a temporary prefix (tests/consumers/run.sh),
#   4. meson build in build-meson/ (clang, without OpenMP, so the serial code path is tested too,
#      and with AddressSanitizer + UndefinedBehaviorSanitizer) and `meson test`,
#   5. the Python parity suite under the sanitizers (build-asan/), the OpenMP kernels under
#      ThreadSanitizer (build-tsan/) and every fuzz target (build-fuzz/) (scripts/sanitizers.sh).
# A failing ctest does not stop the meson half; the exit status is non-zero if anything failed.
# Environment: INSTA_DM_JOBS (parallel jobs, default nproc); INSTA_DM_SANITIZERS=0 builds
# build-meson/ with the default compiler at -O2 instead and skips step 5.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
source scripts/common.sh

timings=()
failed=()
t_start=$SECONDS
summary() {
  printf '\n==== timings (wall, %ds in all)\n' $((SECONDS - t_start))
  printf '  %s\n' "${timings[@]}"
}
trap summary EXIT

# phase NAME COMMAND...: runs it, records its wall time; a build phase that fails stops the script.
phase() {
  local name="$1" t0=$SECONDS rc=0
  shift
  printf '\n==== %s\n' "$name"
  "$@" || rc=$?
  timings+=("$(printf '%-16s %4ds%s' "$name" $((SECONDS - t0)) "$([[ $rc -eq 0 ]] || echo '  FAILED')")")
  return $rc
}
# test NAME COMMAND...: the same, but a failure is recorded and the script goes on.
test_phase() { phase "$@" || failed+=("$1"); }

source scripts/sanitizers.sh
sanitize=1
[[ "${INSTA_DM_SANITIZERS:-1}" != 0 ]] || sanitize=0
meson_flavour=asan
[[ $sanitize == 1 ]] || meson_flavour=plain

phase "packages" insta_dm_ensure_packages
phase "cmake configure" insta_dm_configure_cmake
phase "cmake build" cmake --build build -j "$INSTA_DM_JOBS"
test_phase "ctest" ctest --test-dir build --output-on-failure -j "$INSTA_DM_JOBS"
phase "meson setup" insta_dm_meson_setup "$meson_flavour"
phase "meson compile" insta_dm_meson_compile
test_phase "meson test" insta_dm_meson_test "$meson_flavour"

# 5. Sanitizers and fuzzing (scripts/sanitizers.sh): the Python parity suite under ASan + UBSan
#    (with OpenMP), TSan over the OpenMP kernels, every fuzz target for 5 s.
if [[ $sanitize == 1 ]]; then
  phase "asan-py build" insta_dm_asan_python_build
  test_phase "asan-py test" insta_dm_asan_python_test
  phase "tsan build" insta_dm_tsan_build
  test_phase "tsan test" insta_dm_tsan_test
  test_phase "fuzz" insta_dm_fuzz_run
fi

if [[ ${#failed[@]} -gt 0 ]]; then
  printf '\n==== FAILED: %s\n' "${failed[*]}"
  exit 1
fi
printf '\n==== all tests passed\n'
