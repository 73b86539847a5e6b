#!/usr/bin/env bash
# The study of docs/experiments.md "what moves the object motions and depths": how the weights of
# L_t and L_h (eq. 22, 23) move the Obj-PoseNet's motions and the objects' depth on the synthetic data.
#   scripts/study_object_weights.sh [OUT (default out/study_object_weights)] [JOBS (default 2)]
# Runs, one thread each, JOBS at a time (hours on two cores):
#   oracle_lt{0,0.1,1}: the true depth (--oracle-depth --no-augment), 600 steps, lambda_t 0 / 0.1 / 1;
#   lt1_s{0,1}, lh10_s{0,1}: the learned depth, 1200 steps, lambda_t = 1 or lambda_h = 0.01, seeds 0, 1;
#   paper_s{0,1}: the paper's weights, the same seeds (the baseline of both).
# Then prints each run's ground-truth motion checks per 100 steps (scripts/log_windows.py) and its
# held-out AbsRel per 100 steps (eval_log.csv: all / background / object, parked / moving / with camera).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
out="${1:-out/study_object_weights}" jobs="${2:-2}"
train=build/apps/insta_dm_train
[[ -x $train ]] || { echo "build $train first (scripts/train.sh builds it)" >&2; exit 2; }
mkdir -p "$out"
runs=(
  "oracle_lt0   --oracle-depth --no-augment --steps 600 --weights 1,0.5,0.05,0,0.001"
  "oracle_lt0.1 --oracle-depth --no-augment --steps 600 --weights 1,0.5,0.05,0.1,0.001"
  "oracle_lt1   --oracle-depth --no-augment --steps 600 --weights 1,0.5,0.05,1,0.001"
  "paper_s0 --seed 0 --eval-every 100" "paper_s1 --seed 1 --eval-every 100"
  "lt1_s0  --seed 0 --eval-every 100 --weights 1,0.5,0.05,1,0.001"
  "lt1_s1  --seed 1 --eval-every 100 --weights 1,0.5,0.05,1,0.001"
  "lh10_s0 --seed 0 --eval-every 100 --weights 1,0.5,0.05,0.1,0.01"
  "lh10_s1 --seed 1 --eval-every 100 --weights 1,0.5,0.05,0.1,0.01"
)
printf '%s\n' "${runs[@]}" | xargs -P "$jobs" -L 1 bash -c \
  'name=$0; "'"$train"'" train --threads 1 --no-pictures -q --out "'"$out"'/$name" "$@" > "'"$out"'/$name.txt" 2>&1 \
     && echo "done $name" || echo "FAILED $name (see '"$out"'/$name.txt)"'
for r in "${runs[@]}"; do
  name=${r%% *}
  /usr/bin/python3 scripts/log_windows.py "$out/$name/log.csv"
  if [[ -f $out/$name/eval_log.csv ]]; then
    echo "held-out AbsRel (step, all, background, object, parked, moving, with the camera):"
    cut -d, -f1-4,11-13 "$out/$name/eval_log.csv" | tail -n +2
  fi
  echo
done
