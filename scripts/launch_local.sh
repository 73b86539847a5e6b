#!/usr/bin/env bash
# Starts N processes of a data-parallel program on this machine with torchrun's environment
# (RANK 0..N-1, WORLD_SIZE N, LOCAL_RANK, MASTER_ADDR 127.0.0.1, MASTER_PORT a free port unless set),
# waits for them, and when one fails ends the others and exits with its status.
#   scripts/launch_local.sh N PROGRAM [ARGS...]
# scripts/train.sh --nproc N runs build/apps/insta_dm_train train through it.
# Environment: INSTA_DM_LAUNCH_THREADS (threads per process, default: the cores / N, at least 1;
# passed as --threads unless ARGS has one).
set -uo pipefail
if [[ $# -lt 2 || ! "$1" =~ ^[1-9][0-9]*$ ]]; then
  echo "usage: $0 N PROGRAM [ARGS...] (N >= 1 processes)" >&2
  exit 2
fi
n="$1"
shift
prog=("$@")
has_threads=0
for a in "$@"; do [[ "$a" == --threads || "$a" == --threads=* ]] && has_threads=1; done
if [[ $has_threads -eq 0 ]]; then
  cores="$(nproc 2>/dev/null || echo 1)"
  threads="${INSTA_DM_LAUNCH_THREADS:-$(((cores / n) > 0 ? cores / n : 1))}"
  prog+=(--threads "$threads")
fi
port="${MASTER_PORT:-}"
if [[ -z "$port" ]]; then
  # A free port: bind port 0 and read what the kernel chose (a small race, as torchrun's own).
  port="$(/usr/bin/python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])' 2>/dev/null ||
    echo $((20000 + RANDOM % 20000)))"
fi
pids=()
stop_all() {
  local p
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null; done
  sleep 1
  for p in "${pids[@]}"; do kill -KILL "$p" 2>/dev/null; done
}
trap 'stop_all; exit 130' INT TERM
for ((r = 0; r < n; ++r)); do
  RANK=$r WORLD_SIZE=$n LOCAL_RANK=$r MASTER_ADDR=127.0.0.1 MASTER_PORT=$port "${prog[@]}" &
  pids+=($!)
done
status=0
running=("${pids[@]}")
while [[ ${#running[@]} -gt 0 ]]; do
  finished=""
  rc=0
  wait -n -p finished "${running[@]}" || rc=$?
  [[ -z "$finished" ]] && break
  rest=()
  for p in "${running[@]}"; do [[ "$p" != "$finished" ]] && rest+=("$p"); done
  running=("${rest[@]}")
  if [[ $rc -ne 0 ]]; then
    r=0
    for ((i = 0; i < n; ++i)); do [[ "${pids[$i]}" == "$finished" ]] && r=$i; done
    echo "launch_local.sh: rank $r (pid $finished) exited with status $rc: ending the others" >&2
    status=$rc
    stop_all
    wait 2>/dev/null
    break
  fi
done
exit $status
