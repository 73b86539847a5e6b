#!/usr/bin/env bash
# Builds the libFuzzer targets (every tests/fuzz/fuzz_*.cpp) with clang and runs each one on its
# seed corpus (tests/fuzz/corpus/<name>/, read only: new inputs go to a scratch folder).
#
#   tests/fuzz/run.sh [--build-dir DIR] [--time SECONDS] [--runs N] [--jobs J] [--keep-corpus DIR] [NAME...]
#
#   --time SECONDS  libFuzzer's -max_total_time per target (default 5; what CI runs)
#   --runs N        -runs=N instead of a time (exactly N inputs per target)
#   --jobs J        build jobs, and targets fuzzed at a time (default INSTA_DM_JOBS or 2)
#   --keep-corpus DIR  keep each target's grown corpus in DIR/<name>/ (for long runs, README.md)
#   NAME...         only these targets (fuzz_NAME), default all
# Exit status 1 if a target crashed (the input is saved under BUILD/artifacts/<name>/).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
src="$(cd "$here/../.." && pwd)"
build="$src/build-fuzz"
time_s=5
runs=""
jobs="${INSTA_DM_JOBS:-2}"
keep=""
names=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --build-dir) build="$2"; shift 2 ;;
    --time) time_s="$2"; shift 2 ;;
    --runs) runs="$2"; shift 2 ;;
    --jobs) jobs="$2"; shift 2 ;;
    --keep-corpus) keep="$2"; shift 2 ;;
    -h|--help) sed -n '2,12p' "${BASH_SOURCE[0]}"; exit 0 ;;
    -*) echo "run.sh: unknown argument '$1'" >&2; exit 2 ;;
    *) names+=("$1"); shift ;;
  esac
done
if [[ ${#names[@]} -eq 0 ]]; then
  for f in "$here"/fuzz_*.cpp; do b="$(basename "$f" .cpp)"; names+=("${b#fuzz_}"); done
fi

cmake -S "$here" -B "$build" -G Ninja -DCMAKE_CXX_COMPILER="${FUZZ_CXX:-clang++}" >/dev/null
targets=()
for n in "${names[@]}"; do targets+=("fuzz_$n"); done
ninja -C "$build" -j"$jobs" "${targets[@]}"

# Scratch (each input is written to a file there, and the grown corpus) on tmpfs when there is one:
# on a disk, file creation costs more than the readers.
tmp="${TMPDIR:-/tmp}"
[[ -d /dev/shm && -w /dev/shm ]] && tmp=/dev/shm
scratch="$(mktemp -d "$tmp/insta_dm_fuzz.XXXXXX")"
trap 'rm -rf "$scratch"' EXIT
export INSTA_DM_FUZZ_TMP="$scratch"
limit=(-max_total_time="$time_s")
[[ -n "$runs" ]] && limit=(-runs="$runs")
# One target; its status line when it ends. JOBS targets run at a time.
run_one() {
  local n="$1" corpus seeds=() log start execs
  corpus="$scratch/corpus_$n"
  [[ -n "$keep" ]] && corpus="$keep/$n"
  mkdir -p "$corpus" "$build/artifacts/$n"
  [[ -d "$here/corpus/$n" ]] && seeds=("$here/corpus/$n")
  log="$build/fuzz_$n.log"
  start=$SECONDS
  # -malloc_limit_mb: an input of a few KB that makes a reader allocate 256 MB is a finding (a size
  # taken from a header and not checked); -timeout: a single input running 10 s is one too.
  if "$build/fuzz_$n" -rss_limit_mb=2048 -malloc_limit_mb=256 -timeout=10 -print_final_stats=1 \
       -artifact_prefix="$build/artifacts/$n/" "${limit[@]}" "$corpus" "${seeds[@]}" >"$log" 2>&1; then
    execs="$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)"
    printf 'fuzz_%-16s ok   %10s executions in %3d s\n' "$n" "${execs:-?}" "$((SECONDS - start))"
  else
    printf 'fuzz_%-16s FAILED (log: %s, input under %s)\n%s\n' "$n" "$log" "$build/artifacts/$n/" "$(tail -40 "$log")"
    return 1
  fi
}
failed=0
running=0
for n in "${names[@]}"; do
  if [[ $running -ge $jobs ]]; then
    wait -n || failed=1
    running=$((running - 1))
  fi
  run_one "$n" &
  running=$((running + 1))
done
while [[ $running -gt 0 ]]; do
  wait -n || failed=1
  running=$((running - 1))
done
exit $failed
