#!/usr/bin/env bash
# The sanitizer and fuzzing stages of scripts/test.sh (source it there; or run it alone:
# scripts/sanitizers.sh [asan] [asan-python] [tsan] [fuzz], default all four). Each has its own
# build folder:
#
#   asan         build-meson/: every Catch2 test and library example, built by meson with clang,
#                -fsanitize=address,undefined -fno-sanitize-recover=all -O1 and without OpenMP (so
#                the serial code path of every pixel loop, INSTA_DM_NO_OPENMP, is tested too): any
#                report fails the test; LeakSanitizer on. Then `meson test`, without
#                example_gauss_newton_pose (100+ s under ASan; it calls the reprojection and pose
#                code the tests exercise) and test_objective without its three largest
#                finite-difference cases (INSTA_DM_ASAN_OBJECTIVE_SPEC). A canary
#                (tests/sanitizers/asan_canary.cpp) checks first that the flags catch a heap
#                overflow and a signed overflow.
#   asan-python  build-asan/: the Python extension, built by CMake with clang, the same sanitizer
#                flags and OpenMP (libomp), then the Python parity suite (tests/python) run by
#                /usr/bin/python3 with the sanitizer runtime preloaded and two OpenMP threads, so
#                the parallel code path runs under ASan + UBSan too. LeakSanitizer is off there
#                (CPython and torch keep their allocations until exit).
#   tsan         build-tsan/: the [parallel] test cases (1 and 2 threads, bitwise equal) of the OpenMP
#                kernels (forward and inverse warp, SSIM, every loss term, instance synthesis), built by
#                clang -fsanitize=thread with LLVM's libomp, run with 2 and 4 threads and libomp's Archer tool
#                (OMP_TOOL_LIBRARIES), which tells TSan about OpenMP's barriers, so that races between the
#                threads of a parallel loop are reported and libomp's own synchronisation is not.
#                What it cannot see: libomp itself is not instrumented (ignore_noninstrumented_modules=1),
#                and libgomp (GCC's runtime, the one the main build uses) not at all: with it TSan reports
#                false races at every barrier, so this stage uses clang's libomp; the kernels' code is the
#                same under either runtime (one `#pragma omp parallel for` each, no runtime calls but
#                omp_get_thread_num / omp_get_max_threads).
#   fuzz         build-fuzz/: every tests/fuzz/fuzz_*.cpp for INSTA_DM_FUZZ_TIME seconds (default 5)
#                each on its seed corpus (tests/fuzz/run.sh, tests/fuzz/README.md).
# Environment: INSTA_DM_JOBS (parallel jobs), INSTA_DM_SAN_CXX (default clang++).

INSTA_DM_SAN_CXX="${INSTA_DM_SAN_CXX:-clang++}"
INSTA_DM_ARCHER="${INSTA_DM_ARCHER:-/usr/lib/llvm-14/lib/libarcher.so}"

# The OpenMP kernels' thread tests (Catch2 tag [parallel]).
INSTA_DM_TSAN_TESTS=(test_forward_warp test_inverse_warp test_ssim test_losses test_instance_synthesis)

insta_dm_san_configure() {  # insta_dm_san_configure DIR FLAGS [CMAKE ARGS...]
  cmake -S . -B "$1" -G Ninja -DCMAKE_CXX_COMPILER="$INSTA_DM_SAN_CXX" \
    -DCMAKE_BUILD_TYPE=RelWithDebInfo "-DCMAKE_CXX_FLAGS_RELWITHDEBINFO=-O1 -gline-tables-only" \
    "-DCMAKE_CXX_FLAGS=$2 -fno-omit-frame-pointer" "-DCMAKE_EXE_LINKER_FLAGS=$2" \
    -DINSTA_DM_BUILD_TESTS=ON -DINSTA_DM_TEST_CONSUMERS=OFF -DINSTA_DM_INSTALL=OFF "${@:3}"
}

INSTA_DM_ASAN_FLAGS="-fsanitize=address,undefined -fno-sanitize-recover=all"

# meson setup of build-meson/: sanitized (clang, ASan + UBSan, -O1) or, with "plain", the
# compiler's default (g++) at -O2; a build of the other flavour is wiped first (meson cannot change
# the compiler of a build folder).
insta_dm_meson_setup() {  # insta_dm_meson_setup asan|plain
  local flavour="$1" opts=(-Dopenmp=disabled -Db_ndebug=false) env_cxx=()
  if [[ "$flavour" == asan ]]; then
    opts+=(-Doptimization=1 -Db_sanitize=address,undefined -Db_lundef=false
           "-Dcpp_args=-fno-sanitize-recover=all -fno-omit-frame-pointer -gline-tables-only"
           "-Dcpp_link_args=-fno-sanitize-recover=all")
    env_cxx=(CXX="$INSTA_DM_SAN_CXX")
  else
    opts+=(-Doptimization=2)
  fi
  if [[ -f build-meson/meson-info/meson-info.json && "$(cat build-meson/.insta_dm_flavour 2>/dev/null)" == "$flavour" ]]; then
    meson setup --reconfigure build-meson "${opts[@]}"
  else
    rm -rf build-meson
    env "${env_cxx[@]}" meson setup build-meson "${opts[@]}" && echo "$flavour" > build-meson/.insta_dm_flavour
  fi
}
insta_dm_meson_compile() { meson compile -C build-meson -j "$INSTA_DM_JOBS"; }

# The canary (tests/sanitizers/asan_canary.cpp): with these flags a heap overflow and a signed
# overflow must stop it, and the clean run must not.
insta_dm_asan_canary() {  # insta_dm_asan_canary DIR
  # shellcheck disable=SC2086
  "$INSTA_DM_SAN_CXX" -O1 -g $INSTA_DM_ASAN_FLAGS tests/sanitizers/asan_canary.cpp -o "$1/asan_canary" || return 1
  "$1/asan_canary" >/dev/null || { echo "asan: false report on clean code" >&2; return 1; }
  local bad
  for bad in heap ub; do
    if "$1/asan_canary" "$bad" >/dev/null 2>&1; then
      echo "asan: the canary's '$bad' error was not reported: this stage would miss it" >&2
      return 1
    fi
  done
  echo "-- asan canary: heap overflow and signed overflow reported, clean run clean"
}

# test_objective's three largest finite-difference cases take ~95% of its time under ASan (about
# 9 minutes on a busy 2-core machine); the other cases run the same objective code (forward,
# backward, three-frame scheme, §3.3 scaling) at a fraction of the cost. They run in the main suite.
INSTA_DM_ASAN_OBJECTIVE_SPEC=("~*weighted total*" "~*through the Obj-PoseNet inputs*" "~*other configurations*")
insta_dm_meson_test() {  # insta_dm_meson_test asan|plain
  if [[ "$1" != asan ]]; then
    meson test -C build-meson --print-errorlogs --num-processes "$INSTA_DM_JOBS"
    return
  fi
  local rc=0 tests
  insta_dm_asan_canary build-meson || return 1
  export ASAN_OPTIONS="detect_leaks=1:check_initialization_order=1:strict_init_order=1"
  export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
  mapfile -t tests < <(meson test -C build-meson --list 2>/dev/null | grep -E '^[A-Za-z0-9_]+$' | grep -Ev '^(test_objective|example_gauss_newton_pose)$')
  meson test -C build-meson --print-errorlogs --num-processes "$INSTA_DM_JOBS" "${tests[@]}" || rc=1
  echo "-- test_objective without its three largest finite-difference cases"
  build-meson/tests/test_objective "${INSTA_DM_ASAN_OBJECTIVE_SPEC[@]}" || rc=1
  unset ASAN_OPTIONS UBSAN_OPTIONS
  return $rc
}

# torch.autograd.gradcheck of the instance-wise synthesis and of the whole objective: ~80% of the
# suite's time under ASan (220 of 277 s on a busy 2-core machine), the same forward and backward
# code that the parity tests (test_parity_instance, _objective, _training_objective) run here and
# test_objective's finite differences run in the meson stage. They run in the main suite.
INSTA_DM_ASAN_PYTHON_DESELECT="not (instance_wise_synthesis_gradcheck or pair_detached_defaults or objective_gradcheck)"
insta_dm_asan_python_build() {
  insta_dm_san_configure build-asan "$INSTA_DM_ASAN_FLAGS" -DINSTA_DM_BUILD_PYTHON=ON &&
    cmake --build build-asan -j "$INSTA_DM_JOBS" --target insta_dm_python
}
insta_dm_asan_python_test() {
  local rt rc=0
  rt="$("$INSTA_DM_SAN_CXX" -print-file-name=libclang_rt.asan-x86_64.so)"
  if [[ ! -f "$rt" ]]; then
    echo "asan-python: the shared ASan runtime ($rt) is missing (apt install libclang-rt-14-dev)" >&2
    return 1
  fi
  # The extension leaves the sanitizer runtime to the process: preload it (it carries UBSan's too).
  env LD_PRELOAD="$rt" PYTHONPATH=build-asan/python OMP_NUM_THREADS=2 OMP_WAIT_POLICY=passive \
    ASAN_OPTIONS="detect_leaks=0" UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1" \
    /usr/bin/python3 -m pytest -q -p no:cacheprovider tests/python -k "$INSTA_DM_ASAN_PYTHON_DESELECT" || rc=1
  return $rc
}

insta_dm_tsan_build() {
  insta_dm_san_configure build-tsan "-fsanitize=thread" &&
    cmake --build build-tsan -j "$INSTA_DM_JOBS" --target "${INSTA_DM_TSAN_TESTS[@]}"
}
insta_dm_tsan_test() {
  if [[ ! -f "$INSTA_DM_ARCHER" ]]; then
    echo "tsan: $INSTA_DM_ARCHER not found (apt install libomp-14-dev)" >&2
    return 1
  fi
  if ! grep -q '^OpenMP_CXX_FOUND:INTERNAL=TRUE\|^OpenMP_CXX_FLAGS:STRING=-fopenmp' build-tsan/CMakeCache.txt; then
    echo "tsan: build-tsan has no OpenMP: nothing parallel to check" >&2
    return 1
  fi
  local t n rc=0
  local tsan_env=(OMP_TOOL_LIBRARIES="$INSTA_DM_ARCHER" OMP_WAIT_POLICY=passive
                  TSAN_OPTIONS="halt_on_error=1:ignore_noninstrumented_modules=1:second_deadlock_stack=1")
  # The canary: TSan must report its race, and not its race-free loop.
  "$INSTA_DM_SAN_CXX" -O1 -g -fsanitize=thread -fopenmp=libomp tests/sanitizers/tsan_race_canary.cpp \
    -o build-tsan/tsan_race_canary || return 1
  env OMP_NUM_THREADS=2 "${tsan_env[@]}" build-tsan/tsan_race_canary >/dev/null || { echo "tsan: false report on race-free code" >&2; return 1; }
  if env OMP_NUM_THREADS=2 "${tsan_env[@]}" build-tsan/tsan_race_canary race >/dev/null 2>&1; then
    echo "tsan: the canary's data race was not reported: this stage would miss races" >&2
    return 1
  fi
  echo "-- tsan canary: race reported, race-free loop clean"
  for n in 2 4; do
    for t in "${INSTA_DM_TSAN_TESTS[@]}"; do
      echo "-- $t [parallel], OMP_NUM_THREADS=$n"
      env OMP_NUM_THREADS=$n "${tsan_env[@]}" "build-tsan/tests/$t" "[parallel]" || rc=1
    done
  done
  return $rc
}

insta_dm_fuzz_run() {
  tests/fuzz/run.sh --build-dir build-fuzz --time "${INSTA_DM_FUZZ_TIME:-5}" --jobs "$INSTA_DM_JOBS"
}

if [[ "${BASH_SOURCE[0]}" == "$0" ]]; then  # run directly
  set -euo pipefail
  cd "$(dirname "${BASH_SOURCE[0]}")/.."
  INSTA_DM_JOBS="${INSTA_DM_JOBS:-$(nproc 2>/dev/null || echo 2)}"
  stages=("$@")
  [[ ${#stages[@]} -eq 0 ]] && stages=(asan asan-python tsan fuzz)
  rc=0
  for s in "${stages[@]}"; do
    t0=$SECONDS
    case "$s" in
      asan) insta_dm_meson_setup asan && insta_dm_meson_compile && insta_dm_meson_test asan || rc=1 ;;
      asan-python) insta_dm_asan_python_build && insta_dm_asan_python_test || rc=1 ;;
      tsan) insta_dm_tsan_build && insta_dm_tsan_test || rc=1 ;;
      fuzz) insta_dm_fuzz_run || rc=1 ;;
      *) echo "sanitizers.sh: unknown stage '$s' (asan, asan-python, tsan, fuzz)" >&2; exit 2 ;;
    esac
    echo "== $s: $((SECONDS - t0)) s"
  done
  exit $rc
fi
