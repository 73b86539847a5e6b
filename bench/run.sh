#!/usr/bin/env bash
# bench/run.sh: every hot operation of insta_dm against its plain-PyTorch equivalent
# (tests/python/reference_impl.py) in one process, same inputs, same threads, calls alternated;
# prints one markdown table and writes JSON (bench/bench_python.py does the timing; see its
# docstring and bench/README.md).
#
#   bench/run.sh [--quick] [--build-dir DIR] [--src DIR] [--json FILE] [bench_python.py options...]
#
# Builds the Python bindings in their own build tree (default build-bench/) with the flags the
# figures need: -O3 -DNDEBUG (add -march=native with INSTA_DM_BENCH_MARCH=native). --src builds
# the bindings of another source tree (e.g. an exported older commit, for a before/after pair);
# the benchmark script itself is always this tree's. --quick: 64x208 only, B = 2, 3 repeats
# (seconds; a smoke check, not a figure).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
src="$here" build="" json="" quick=0 pass=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --quick) quick=1 ;;
    --build-dir) build="$2"; shift ;;
    --src) src="$(cd "$2" && pwd)"; shift ;;
    --json) json="$2"; shift ;;
    *) pass+=("$1") ;;
  esac
  shift
done
build="${build:-$here/build-bench}"
flags="-O3 -DNDEBUG${INSTA_DM_BENCH_MARCH:+ -march=$INSTA_DM_BENCH_MARCH}"
if [[ ! -f "$build/CMakeCache.txt" ]]; then
  cmake -S "$src" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release "-DCMAKE_CXX_FLAGS_RELEASE=$flags" \
    -DINSTA_DM_BUILD_PYTHON=ON -DINSTA_DM_BUILD_TESTS=OFF -DINSTA_DM_BUILD_TORCH_EXAMPLES=OFF \
    -DINSTA_DM_TEST_CONSUMERS=OFF -DINSTA_DM_INSTALL=OFF >/dev/null
else
  cmake "-DCMAKE_CXX_FLAGS_RELEASE=$flags" "$build" >/dev/null
fi
ninja -C "$build" -j "${INSTA_DM_JOBS:-2}" insta_dm_python >/dev/null
json="${json:-$build/bench.json}"
if [[ $quick -eq 1 ]]; then
  pass=(--sizes 64x208 --batch 2 --repeats 3 "${pass[@]}")
fi
PYTHONPATH="$build/python" /usr/bin/python3 "$here/bench/bench_python.py" --json "$json" \
  --flags "$flags" "${pass[@]}"
