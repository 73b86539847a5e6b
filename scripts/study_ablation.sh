#!/usr/bin/env bash
# The Table 3 study over seeds: trains the six configurations (or --variants) for every seed at one
# budget, one thread each, JOBS runs at a time, then writes the table with mean and spread and the
# learning curves (scripts/summarise_ablation.py):
#
#   scripts/study_ablation.sh [--steps 1200] [--seeds 0,1,2] [--jobs 2] [--eval-every 100]
#                             [--variants full,forward,...] [--out out/study_ablation]
#                             [--train build/apps/insta_dm_train] [-- TRAIN ARGS...]
#
# Each run is `insta_dm_train train --variant V --seed S --threads 1 --steps N --eval-every E
# TRAIN ARGS` into OUT/V/seed_S/ (its console in OUT/V/seed_S.txt). A run whose eval.json exists is
# kept, one with a checkpoint is resumed (--resume: the same result as without the break), so the
# command can be stopped and rerun. Writes OUT/table.md, OUT/table.json and OUT/curves.png. Needs build/apps/insta_dm_train
# (scripts/train.sh builds it), or --train: a copy of it, so that a rebuild cannot change a study under way.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

steps=1200 seeds=0,1,2 jobs=2 eval_every=100 out=out/study_ablation
variants=baseline,baseline+gc,inverse,inverse+gc,forward,full
extra=() train=build/apps/insta_dm_train
while [[ $# -gt 0 ]]; do
  case "$1" in
    --steps) steps="$2"; shift 2 ;;
    --seeds) seeds="$2"; shift 2 ;;
    --jobs) jobs="$2"; shift 2 ;;
    --eval-every) eval_every="$2"; shift 2 ;;
    --variants) variants="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --train) train="$2"; shift 2 ;;
    --) shift; extra=("$@"); break ;;
    -h|--help) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "study_ablation.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
for n in "$steps" "$jobs" "$eval_every"; do
  [[ "$n" =~ ^[1-9][0-9]*$ ]] || { echo "study_ablation.sh: expected a positive integer, got '$n'" >&2; exit 2; }
done
[[ -x $train ]] || { echo "build $train first (scripts/train.sh builds it)" >&2; exit 2; }
mkdir -p "$out"
printf '%s\n' "steps=$steps seeds=$seeds variants=$variants eval_every=$eval_every extra=${extra[*]:-}" > "$out/study.txt"

runs=()
IFS=, read -ra vs <<< "$variants"
IFS=, read -ra ss <<< "$seeds"
for s in "${ss[@]}"; do  # seed by seed: a study stopped early has every configuration of its first seeds
  for v in "${vs[@]}"; do
    [[ -f "$out/$v/seed_$s/eval.json" ]] || runs+=("$v $s")
  done
done
echo "study_ablation: ${#runs[@]} runs to do in $out, $jobs at a time"
extra_args="${extra[*]:-}"  # split again by the runner: TRAIN ARGS must not contain spaces
export train out steps eval_every extra_args
if [[ ${#runs[@]} -gt 0 ]]; then
  printf '%s\n' "${runs[@]}" | xargs -P "$jobs" -L 1 bash -c '
    v=$0 s=$1 resume=""
    mkdir -p "$out/$v"
    [[ -f "$out/$v/seed_$s/checkpoint.pt" ]] && resume=--resume
    # shellcheck disable=SC2086
    if "$train" train --variant "$v" --seed "$s" --threads 1 --steps "$steps" --eval-every "$eval_every" \
         --no-pictures -q --out "$out/$v/seed_$s" $resume $extra_args >> "$out/$v/seed_$s.txt" 2>&1; then
      echo "done $v seed $s"
    else
      echo "FAILED $v seed $s (see $out/$v/seed_$s.txt)"
    fi'
fi
/usr/bin/python3 scripts/summarise_ablation.py "$out" --variants "$variants" --seeds "$seeds"
