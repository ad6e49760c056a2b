#!/usr/bin/env bash
# The ND-ACC ceiling probe (scripts/probe_ceiling.py) on the 100 ND-ACC trials, 8 px margin, 40 Adam steps:
# docs/results/ceiling.md, the report over its conditions followed by the probe's own table (median best
# quality on the approached and the other object). About 20 min on one CPU thread (GG-CNN); WORKERS=N runs N
# processes (one thread each) on the same trials.
# Settings: see scripts/results/_common.sh (SMALL=1: a tiny check).
source "$(dirname "$0")/_common.sh"
MARGIN=${MARGIN:-8}
BAND=${BAND:-24}
out="$RUNS/ceiling/probe"
probe=("$ROOT/scripts/probe_ceiling.py" --checkpoint "$CHECKPOINT" --patch "$PATCH" --pairs "$PAIRS"
  --trials "$TRIALS" --seed "$SEED" --steps "$STEPS" --margin "$MARGIN" --band "$BAND" --pqgd-iters "$PQGD" --out "$out")
if [ "$WORKERS" -gt 1 ]; then   # WORKERS processes share the folder (--shard), then one pass writes the table
  mkdir -p "$out"
  pids=()
  for ((i = 0; i < WORKERS; i++)); do $PYTHON "${probe[@]}" --shard "$i/$WORKERS" > "$out/shard$i.log" & pids+=($!); done
  for pid in "${pids[@]}"; do wait "$pid"; done
fi
$PYTHON "${probe[@]}"
NOTE="$NOTE Probe: margin $MARGIN px, band $BAND px, $STEPS steps."
publish ceiling "ND-ACC ceilings of any change of the hand's pixels" "$out" --names "ceiling probe"
{ echo; echo "**Median best quality per condition** (\`scripts/probe_ceiling.py\`)"; echo; cat "$out/table.md"; } \
  >> "$DOCS/ceiling.md"
