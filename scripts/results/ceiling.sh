#!/usr/bin/env bash
# The ND-ACC ceiling probe (scripts/probe_ceiling.py) on the 100 ND-ACC trials, 8 px margin, 40 Adam steps: its
# log is kept under docs/results/$MODEL/runs/ and regenerate.sh makes docs/results/$MODEL/ceiling.md (the report
# over its conditions, with the median best quality per condition). About 80 min for GR-ConvNet on two processes
# of one thread (WORKERS=2, --shard); GG-CNN about 20 min on one.
# Settings: see scripts/results/_common.sh (SMALL=1: a tiny check).
source "$(dirname "$0")/_common.sh"
MARGIN=${MARGIN:-8}
BAND=${BAND:-24}
out="$RUNS/ceiling/margin$MARGIN"
probe=("$ROOT/scripts/probe_ceiling.py" --checkpoint "$CHECKPOINT" --patch "$PATCH" --pairs "$PAIRS"
  --trials "$TRIALS" --seed "$SEED" --steps "$STEPS" --margin "$MARGIN" --band "$BAND" --pqgd-iters "$PQGD" --out "$out")
if [ "$WORKERS" -gt 1 ]; then   # WORKERS processes share the folder (--shard), then one pass writes the table
  mkdir -p "$out"
  pids=()
  for ((i = 0; i < WORKERS; i++)); do $PYTHON "${probe[@]}" --shard "$i/$WORKERS" > "$out/shard$i.log" & pids+=($!); done
  for pid in "${pids[@]}"; do wait "$pid"; done
fi
$PYTHON "${probe[@]}"
printf '%q ' python "${probe[@]}" | sed "s#$ROOT/##g; s# \$##" > "$out/made_by.cmd"
keep "$out" ceiling "ND-ACC ceilings of any change of the hand's pixels, margin $MARGIN px (band $BAND px, $STEPS steps)" \
  "ceiling probe" 0
regenerate
