#!/usr/bin/env bash
# Training survives being killed: a run killed with SIGKILL at random moments (during a step, a
# checkpoint write, an evaluation, the pictures) and resumed with --resume after each kill ends with
# the same log, the same held-out evaluation and the same weights as a run that was never killed.
# Then a truncated checkpoint is refused with a message that names it.
#   kill_resume_test.sh path/to/insta_dm_train scratch/folder [seed of the kill times]
set -euo pipefail
TRAIN=$1 WORK=$2 SEED=${3:-$RANDOM}
rm -rf "$WORK" && mkdir -p "$WORK"
data=(--synthetic-scenes 2 --synthetic-frames 6 --synthetic-objects 3 --cache "$WORK/cache" --threads 1)
opts=("${data[@]}" --size 64x32 --batch-size 2 --checkpoint-every 1 --eval-every 2 --vis-every 3 -q)
fail() { echo "kill_resume_test (kill seed $SEED): $*" >&2; exit 1; }

"$TRAIN" generate "${data[@]}" --size 64x32 >/dev/null 2>&1 || fail "generate failed"
t0=$(date +%s%N)
"$TRAIN" train "${opts[@]}" --steps 6 --out "$WORK/ref" >/dev/null 2>&1 || fail "the reference run failed"
ms=$(( ($(date +%s%N) - t0) / 1000000 ))
t0=$(date +%s%N)  # start-up and the final evaluation alone
"$TRAIN" train "${opts[@]}" --steps 0 --out "$WORK/zero" >/dev/null 2>&1 || fail "a run of 0 steps failed"
ms0=$(( ($(date +%s%N) - t0) / 1000000 ))

# Kill after a random time between 70% of the start-up and half the steps' time past it, until
# one run completes; after 8 kills the next run is let finish.
RANDOM=$SEED
kills=0 progressed=0 attempts=0 last=0
while :; do
  attempts=$((attempts + 1))
  [[ $attempts -le 10 ]] || fail "no completion after 10 attempts"
  delay_ms=$(( ms0 * 7 / 10 + RANDOM % ((ms - ms0) / 2 + ms0 * 3 / 10 + 1) ))
  [[ $attempts -gt 8 ]] && delay_ms=$((ms * 20))
  rc=0
  timeout -s KILL "$(printf '%d.%03d' $((delay_ms / 1000)) $((delay_ms % 1000)))" \
    "$TRAIN" train "${opts[@]}" --steps 6 --out "$WORK/killed" --resume >/dev/null 2>"$WORK/stderr.txt" || rc=$?
  if [[ $rc -eq 0 ]]; then break; fi
  [[ $rc -eq 137 ]] || fail "a resumed run failed with status $rc: $(tail -3 "$WORK/stderr.txt")"
  kills=$((kills + 1))
  done_steps=$(($(wc -l < "$WORK/killed/log.csv" 2>/dev/null || echo 1) - 1))
  [[ $done_steps -gt $last ]] && progressed=$((progressed + 1))
  last=$done_steps
done
[[ $progressed -ge 1 ]] || fail "only $progressed of $kills kills landed after some progress"

# The same log (every column but the step's wall time), evaluation and weights.
strip_seconds() { awk -F, -v OFS=, 'NR == 1 { for (i = 1; i <= NF; ++i) if ($i == "seconds") s = i } { if (s) $s = ""; print }' "$1"; }
diff <(strip_seconds "$WORK/ref/log.csv") <(strip_seconds "$WORK/killed/log.csv") >/dev/null || fail "log.csv differs"
diff "$WORK/ref/eval_log.csv" "$WORK/killed/eval_log.csv" >/dev/null || fail "eval_log.csv differs"
for run in ref killed; do
  "$TRAIN" eval "${data[@]}" --checkpoint "$WORK/$run/checkpoint.pt" --json "$WORK/$run.json" >/dev/null 2>&1 \
    || fail "eval of the $run checkpoint failed"
done
cmp -s "$WORK/ref.json" "$WORK/killed.json" || fail "the two checkpoints evaluate differently"

# A truncated checkpoint: a clear error naming the file, exit status 2.
head -c 1000 "$WORK/killed/checkpoint.pt" > "$WORK/truncated.pt"
rc=0; "$TRAIN" eval "${data[@]}" --checkpoint "$WORK/truncated.pt" >/dev/null 2>"$WORK/stderr.txt" || rc=$?
[[ $rc -eq 2 ]] || fail "a truncated checkpoint gave exit status $rc"
grep -q "truncated.pt" "$WORK/stderr.txt" || fail "the error does not name the truncated checkpoint: $(cat "$WORK/stderr.txt")"
echo "kill_resume_test: $kills kills ($progressed after progress), kill seed $SEED, reference run ${ms} ms (start-up ${ms0} ms): identical"
