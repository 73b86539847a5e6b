#!/usr/bin/env bash
# Data-parallel training of insta_dm_train (apps/train/distributed.hpp) on loopback, each part
# starting and stopping its own processes, every wait bounded:
#   equivalence  2 processes x batch 2 reach the parameters of 1 process x batch 4 on the same
#                samples (frozen and synchronised BatchNorm); the ranks' checksums agree after
#                every step (distributed.csv)
#   faults       a rank killed (SIGKILL) or hung (SIGSTOP) mid-run ends the other within the
#                timeout, with a message that names it; rank 0 killed: rank 1 names it
#   config       rank >= world size, an unreachable master, options that differ between ranks
#   resume       2 processes x batch 1, then resumed by 1 process x batch 2 (and the other way):
#                the parameters of an uninterrupted run
#   ddp_test.sh MODE path/to/insta_dm_train scratch/folder path/to/scripts/launch_local.sh
#
# Tolerance of the equivalence: the loss is the same function of the same 4 samples, its gradient
# summed over 2 x 2 samples in another order (and averaged by a float all-reduce), so the
# gradients differ by float rounding (~1e-7 relative); Adam divides by sqrt(v) + 1e-8, which can
# magnify a rounding difference in a gradient near 0 to a fraction of lr per step. The test
# asserts that theta_2x2 - theta_1x4 is at most 1e-3 of theta_1x4 - theta_0 (how far the steps moved
# the weights) in RMS, and that a run on other samples (1 x batch 2) is far outside it (measured:
# RMS ratio 0.35). Measured: 1.6e-6 (2 x 2 against 1 x 4, 3 steps) and 5e-5 (2 x 1 against 1 x 2,
# 4 steps; oneDNN's convolutions round differently for another batch size, and the loss, a log
# variance, cancels). The max norm is that of the few weights whose gradient is near 0, where
# Adam's sign-like step turns rounding into up to lr per step: it is bounded by 0.1 (measured 2e-3
# and 1.5e-2). A resumed run is bitwise the uninterrupted one at the same world size. BatchNorm is frozen (--batch-norm frozen) and the loss per-sample (the
# supervised depth loss, a mean over images): with per-process batch statistics, or the
# self-supervised objective's means over the valid pixels and instances of a batch, 2 x 2 is not
# 1 x 4 (see apps/train/README.md). Synchronised BatchNorm (--batch-norm sync) is compared with
# 1 x 4 in training mode: measured RMS 5.6e-4 against 0.70 for per-process statistics (its
# statistics are summed in double, native BatchNorm's in float, and Adam turns that rounding into
# up to lr per step in the weights whose gradient is near 0: max 0.44); the test asserts RMS
# <= 1e-2 and > 0.1 for the control. The self-supervised objective with synchronised BatchNorm is
# run too, for the checksums.
set -euo pipefail
MODE=$1 TRAIN=$2 WORK=$3/$1 LAUNCH=$4
rm -rf "$WORK" && mkdir -p "$WORK"
data=(--synthetic-scenes 2 --synthetic-frames 6 --synthetic-objects 3 --cache "$3/cache" --size 64x32)
opts=("${data[@]}" --threads 1 -q --no-eval --no-pictures --checkpoint-every 0)
sup=(--supervised-depth --batch-norm frozen)
fail() { echo "ddp_test $MODE: $*" >&2; exit 1; }
PY=/usr/bin/python3  # Debian's, with numpy (scripts/common.sh installs python3-numpy)
[[ -x $PY ]] || PY=python3
# A port nobody listens on (bound, read and released).
free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
# Runs the launcher with a bound on its time.
launch() { timeout -s KILL 120 "$LAUNCH" "$@" --dist-timeout 30; }

# "RMS MAX": the RMS and max of a - b over those of a - c, three .npy files.
compare() {
  "$PY" - "$@" <<'EOF'
import sys
import numpy as np
a, b, c = (np.load(p).astype(np.float64) for p in sys.argv[1:4])
assert a.shape == b.shape == c.shape, (a.shape, b.shape, c.shape)
rms = lambda v: np.sqrt(np.mean(v * v))
print(rms(a - b) / rms(a - c), np.abs(a - b).max() / np.abs(a - c).max())
EOF
}

# The rows of distributed.csv: one per step, the checksum column non-zero (checked every step).
check_dist_csv() {
  local f=$1 steps=$2
  [[ -f "$f" ]] || fail "$f missing"
  [[ $(($(wc -l <"$f") - 1)) -eq $steps ]] || fail "$f: expected $steps rows, got $(($(wc -l <"$f") - 1))"
  ! tail -n +2 "$f" | cut -d, -f7 | grep -qx '0000000000000000' || fail "$f: a step without a checksum"
}

mkdir -p "$3"
(flock 9; "$TRAIN" generate "${data[@]}" >/dev/null 2>&1) 9>"$3/cache.lock" || fail "generate failed"

case "$MODE" in
equivalence)
  "$TRAIN" train "${opts[@]}" "${sup[@]}" --steps 0 --out "$WORK/init" --dump-parameters "$WORK/init.npy" >/dev/null 2>&1 ||
    fail "the run of 0 steps failed"
  "$TRAIN" train "${opts[@]}" "${sup[@]}" --steps 2 --batch-size 4 --sampler epoch --out "$WORK/one" \
    --dump-parameters "$WORK/one.npy" >/dev/null 2>"$WORK/one.txt" || fail "1 x 4 failed: $(tail -3 "$WORK/one.txt")"
  launch 2 "$TRAIN" train "${opts[@]}" "${sup[@]}" --steps 2 --batch-size 2 --out "$WORK/two" \
    --dump-parameters "$WORK/two.npy" >/dev/null 2>"$WORK/two.txt" || fail "2 x 2 failed: $(tail -3 "$WORK/two.txt")"
  "$TRAIN" train "${opts[@]}" "${sup[@]}" --steps 2 --batch-size 2 --sampler epoch --out "$WORK/other" \
    --dump-parameters "$WORK/other.npy" >/dev/null 2>&1 || fail "1 x 2 failed"
  check_dist_csv "$WORK/two/distributed.csv" 2
  [[ ! -e "$WORK/one/distributed.csv" ]] || fail "a single process wrote distributed.csv"
  read -r rms_two max_two < <(compare "$WORK/two.npy" "$WORK/one.npy" "$WORK/init.npy")
  read -r rms_other max_other < <(compare "$WORK/other.npy" "$WORK/one.npy" "$WORK/init.npy")
  echo "|2x2 - 1x4| / |1x4 - initial|: RMS $rms_two, max $max_two; other samples (1x2): RMS $rms_other, max $max_other"
  python3 -c "import sys; sys.exit(0 if $rms_two <= 1e-3 and $max_two <= 0.1 and $rms_other > 0.1 else 1)" ||
    fail "2 x 2 and 1 x 4 differ: RMS $rms_two (tolerance 1e-3), max $max_two (0.1) of the step; other samples: $rms_other"
  # The loss logged (the mean over the ranks) is the 1 x 4 loss.
  python3 - "$WORK/one/log.csv" "$WORK/two/log.csv" <<'EOF' || fail "the logged losses of 2 x 2 and 1 x 4 differ"
import csv, sys
a, b = ([float(r['loss']) for r in csv.DictReader(open(p))] for p in sys.argv[1:3])
print('losses 1x4', a, '2x2', b)
sys.exit(0 if len(a) == len(b) == 2 and all(abs(x - y) <= 1e-5 * abs(x) for x, y in zip(a, b)) else 1)
EOF
  # Synchronised BatchNorm (--batch-norm sync) against 1 x 4 with BatchNorm in training mode: the
  # statistics of the same 12 images; per-process statistics (--batch-norm batch) as the control.
  bn=(--supervised-depth --steps 2)
  "$TRAIN" train "${opts[@]}" "${bn[@]}" --batch-size 4 --sampler epoch --out "$WORK/one_bn" \
    --dump-parameters "$WORK/one_bn.npy" >/dev/null 2>&1 || fail "1 x 4 with BatchNorm failed"
  for mode in sync batch; do
    launch 2 "$TRAIN" train "${opts[@]}" "${bn[@]}" --batch-size 2 --batch-norm $mode --out "$WORK/$mode" \
      --dump-parameters "$WORK/$mode.npy" >/dev/null 2>"$WORK/$mode.txt" || fail "2 x 2 --batch-norm $mode failed: $(tail -3 "$WORK/$mode.txt")"
  done
  read -r rms_sync max_sync < <(compare "$WORK/sync.npy" "$WORK/one_bn.npy" "$WORK/init.npy")
  read -r rms_batch max_batch < <(compare "$WORK/batch.npy" "$WORK/one_bn.npy" "$WORK/init.npy")
  echo "BatchNorm in training mode, |2x2 - 1x4| / |1x4 - initial|: sync RMS $rms_sync (max $max_sync), per process RMS $rms_batch (max $max_batch)"
  python3 -c "import sys; sys.exit(0 if $rms_sync <= 1e-2 and $rms_batch > 0.1 else 1)" ||
    fail "synchronised BatchNorm: RMS $rms_sync (tolerance 1e-2), per process $rms_batch (must exceed 0.1)"
  # The self-supervised objective (variant full) with synchronised BatchNorm: the replicas stay
  # identical (a checksum mismatch would end the run), rank 0 alone writes.
  launch 2 "$TRAIN" train "${opts[@]}" --steps 2 --batch-size 1 --batch-norm sync --out "$WORK/full" >/dev/null 2>"$WORK/full.txt" ||
    fail "2 x 1 of the full variant failed: $(tail -3 "$WORK/full.txt")"
  check_dist_csv "$WORK/full/distributed.csv" 2
  [[ $(($(wc -l <"$WORK/full/log.csv") - 1)) -eq 2 ]] || fail "log.csv of the full variant: not 2 rows"
  ;;

faults)
  # Starts two ranks of a long run; waits until rank 0 has logged 2 steps.
  start_two() {
    port=$(free_port)
    for r in 0 1; do
      # No `timeout` wrapper: the signals must reach insta_dm_train itself. Bounded by expect_end
      # and the EXIT trap; --steps is far more than the test lets them run.
      "$TRAIN" train "${opts[@]}" "${sup[@]}" --steps 100000 --batch-size 1 --dist-timeout 4 \
        --out "$WORK/$1" --rank $r --world-size 2 --master-port "$port" >/dev/null 2>"$WORK/$1.$r.txt" &
      pid[$r]=$!
    done
    for _ in $(seq 900); do
      [[ -f "$WORK/$1/log.csv" && $(wc -l <"$WORK/$1/log.csv") -ge 3 ]] && return 0
      kill -0 "${pid[0]}" 2>/dev/null || fail "$1: rank 0 ended early: $(tail -3 "$WORK/$1.0.txt")"
      sleep 0.1
    done
    fail "$1: no progress within 90 s"
  }
  # Waits for process $1 to end within $2 seconds; its status must be non-zero, stderr $3 must match $4.
  expect_end() {
    local t0=$SECONDS rc=0
    for _ in $(seq $(($2 * 10))); do kill -0 "$1" 2>/dev/null || break; sleep 0.1; done
    kill -0 "$1" 2>/dev/null && { kill -KILL "$1"; fail "$3: still running after $2 s"; }
    wait "$1" || rc=$?
    [[ $rc -ne 0 ]] || fail "$3: ended with status 0"
    grep -q "$4" "$3" || fail "$3 does not say '$4': $(cat "$3")"
    echo "$3: ended after $((SECONDS - t0)) s with status $rc: $(grep -m1 "$4" "$3")"
  }
  pid=()
  trap 'for p in "${pid[@]}"; do kill -KILL "$p" 2>/dev/null || true; done' EXIT
  start_two killed
  kill -KILL "${pid[1]}"
  wait "${pid[1]}" 2>/dev/null || true
  expect_end "${pid[0]}" 30 "$WORK/killed.0.txt" "rank 1 stopped responding"
  start_two hung
  kill -STOP "${pid[1]}"
  expect_end "${pid[0]}" 30 "$WORK/hung.0.txt" "rank 1 stopped responding"
  kill -KILL "${pid[1]}"
  wait "${pid[1]}" 2>/dev/null || true
  start_two master
  kill -KILL "${pid[0]}"
  wait "${pid[0]}" 2>/dev/null || true
  expect_end "${pid[1]}" 30 "$WORK/master.1.txt" "rank 0 .*unreachable"
  ;;

config)
  expect() {  # expect STATUS PATTERN command...: the status and a message within 30 s
    local want=$1 pat=$2 rc=0
    shift 2
    timeout -s KILL 30 "$@" >/dev/null 2>"$WORK/err.txt" || rc=$?
    [[ $rc -eq $want ]] || fail "'$*' exited with $rc, expected $want: $(tail -3 "$WORK/err.txt")"
    grep -q -- "$pat" "$WORK/err.txt" || fail "'$*' does not say '$pat': $(cat "$WORK/err.txt")"
    echo "ok ($rc): $(grep -m1 -- "$pat" "$WORK/err.txt")"
  }
  expect 2 "--rank must be in 0 .. world size - 1 = 1, got 2" "$TRAIN" train "${opts[@]}" --steps 1 --rank 2 --world-size 2 --out "$WORK/a"
  expect 2 "--rank must be in 0 .. world size - 1 = 0, got 1" env RANK=1 "$TRAIN" train "${opts[@]}" --steps 1 --out "$WORK/a"
  expect 2 "environment variable WORLD_SIZE must be an integer" env WORLD_SIZE=two "$TRAIN" train "${opts[@]}" --steps 1 --out "$WORK/a"
  expect 2 "--sampler shuffle is one process's order" "$TRAIN" train "${opts[@]}" --steps 1 --sampler shuffle --world-size 2 --out "$WORK/a"
  t0=$SECONDS
  expect 1 "rank 1 could not reach the master (rank 0's store) at 127.0.0.1:" \
    "$TRAIN" train "${opts[@]}" --steps 1 --rank 1 --world-size 2 --master-port "$(free_port)" --dist-timeout 2 --out "$WORK/a"
  [[ $((SECONDS - t0)) -le 15 ]] || fail "the unreachable master took $((SECONDS - t0)) s (timeout 2 s)"
  expect 1 "not all 2 ranks joined at 127.0.0.1:[0-9]* within [0-9.]* s; missing: 1" "$TRAIN" train "${opts[@]}" --steps 1 --world-size 2 --master-port "$(free_port)" --dist-timeout 2 --out "$WORK/a"
  # Options that differ between the ranks: both end, naming the option and both values.
  for case in "--variant:baseline" "--size:64x64"; do
    key=${case%%:*} value=${case#*:}
    port=$(free_port)
    timeout -s KILL 60 "$TRAIN" train "${opts[@]}" --steps 1 --world-size 2 --rank 0 --master-port "$port" --out "$WORK/m" \
      >/dev/null 2>"$WORK/m0.txt" &
    p0=$!
    rc1=0
    other=("${opts[@]}" "$key" "$value")
    [[ $key == --size ]] && other=("${opts[@]/64x32/$value}")
    timeout -s KILL 60 "$TRAIN" train "${other[@]}" --steps 1 --world-size 2 --rank 1 --master-port "$port" --out "$WORK/m" \
      >/dev/null 2>"$WORK/m1.txt" || rc1=$?
    rc0=0
    wait $p0 || rc0=$?
    [[ $rc0 -eq 2 && $rc1 -eq 2 ]] || fail "mismatched $key: statuses $rc0 $rc1: $(cat "$WORK/m0.txt" "$WORK/m1.txt")"
    for f in "$WORK/m0.txt" "$WORK/m1.txt"; do
      grep -q "the ranks disagree on $key: rank 0 has '.*', rank 1 has '$value'" "$f" || fail "mismatched $key: $(cat "$f")"
    done
    echo "ok: $(grep -m1 disagree "$WORK/m1.txt")"
  done
  # world size 1 creates no process group: an unusable master does not matter.
  "$TRAIN" train "${opts[@]}" --steps 1 --world-size 1 --master-addr 192.0.2.1 --master-port 1 --out "$WORK/w1" >/dev/null 2>&1 ||
    fail "--world-size 1 tried to reach the master"
  ;;

resume)
  run1() { "$TRAIN" train "${opts[@]}" "${sup[@]}" "$@" >/dev/null 2>"$WORK/err.txt" || fail "'$*' failed: $(tail -3 "$WORK/err.txt")"; }
  run2() { launch 2 "$TRAIN" train "${opts[@]}" "${sup[@]}" "$@" >/dev/null 2>"$WORK/err.txt" || fail "2 processes '$*' failed: $(tail -3 "$WORK/err.txt")"; }
  run1 --steps 0 --out "$WORK/init" --dump-parameters "$WORK/init.npy"
  run1 --steps 3 --batch-size 2 --sampler epoch --out "$WORK/ref" --dump-parameters "$WORK/ref.npy"
  # 2 x 1 for 2 steps, then 1 x 2 to step 3 (global batch 2 throughout; one process with
  # --sampler auto continues the checkpoint's epoch order).
  run2 --steps 2 --batch-size 1 --out "$WORK/a"
  run1 --steps 3 --batch-size 2 --out "$WORK/a" --resume --dump-parameters "$WORK/a.npy"
  # 1 x 2 for 1 step, then 2 x 1 to step 3.
  run1 --steps 1 --batch-size 2 --sampler epoch --out "$WORK/b"
  run2 --steps 3 --batch-size 1 --out "$WORK/b" --resume --dump-parameters "$WORK/b.npy"
  for x in a b; do
    [[ $(($(wc -l <"$WORK/$x/log.csv") - 1)) -eq 3 ]] || fail "$x/log.csv: not 3 rows"
    read -r rms mx < <(compare "$WORK/$x.npy" "$WORK/ref.npy" "$WORK/init.npy")
    echo "resumed with another world size ($x): |resumed - uninterrupted| / |uninterrupted - initial|: RMS $rms, max $mx"
    python3 -c "import sys; sys.exit(0 if $rms <= 1e-3 and $mx <= 0.1 else 1)" || fail "$x: differs (RMS $rms, max $mx)"
  done
  # A checkpoint of the one-process shuffle order cannot be continued by several processes.
  "$TRAIN" train "${opts[@]}" --steps 1 --batch-size 2 --out "$WORK/c" >/dev/null 2>&1 || fail "the shuffle run failed"
  rc=0
  launch 2 "$TRAIN" train "${opts[@]}" --steps 2 --batch-size 1 --out "$WORK/c" --resume >/dev/null 2>"$WORK/err.txt" || rc=$?
  [[ $rc -eq 2 ]] && grep -q "was written with --sampler shuffle" "$WORK/err.txt" ||
    fail "resuming a shuffle checkpoint with 2 processes: status $rc: $(cat "$WORK/err.txt")"
  ;;
*) fail "unknown mode" ;;
esac
echo "ddp_test $MODE: passed"
