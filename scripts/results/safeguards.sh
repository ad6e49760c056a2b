#!/usr/bin/env bash
# The safeguards table: every method with and without the gripper-clearance check on any method (--clearance-mm,
# judged by the 3D gripper), on the same 10 x 10 ND-ACC and CH-Rate trials at an 8 px safety margin, each column
# tested against Original-SZ without clearance (paired exact McNemar): the runs are kept under
# docs/results/$MODEL/runs/ and regenerate.sh makes docs/results/$MODEL/safeguards_nd_acc.md and
# safeguards_ch_rate.md. The runs without clearance are the margin-8 runs of nd_acc.sh and ch_rate.sh (shared:
# kept once, a column of both reports).
#   CLEARANCE [10] mm   MARGIN [8] px
#   MIN_HEIGHT [0] mm   > 0 adds a run with clearance and --min-object-height-mm MIN_HEIGHT (no table grasps)
#   PROTOCOLS [nd-acc ch-rate]
#   HAND_AWARE [unset]  a hand-aware checkpoint: adds its original and original-sz rows, clearance 0 and CLEARANCE
# Settings: see scripts/results/_common.sh (SMALL=1: a tiny check).
source "$(dirname "$0")/_common.sh"
CLEARANCE=${CLEARANCE:-10}
MARGIN=${MARGIN:-8}
MIN_HEIGHT=${MIN_HEIGHT:-0}
HAND_AWARE=${HAND_AWARE:-}
for proto in ${PROTOCOLS:-nd-acc ch-rate}; do
  dir=${proto/-/_}
  base="clearance 0 mm"
  runs=("$RUNS/$dir/margin$MARGIN" "$RUNS/safeguards/$dir/clearance$CLEARANCE")
  names=("$base" "clearance $CLEARANCE mm")
  sim_trials "${runs[0]}" --protocol "$proto" --safety-margin-px "$MARGIN"
  sim_trials "${runs[1]}" --protocol "$proto" --safety-margin-px "$MARGIN" --clearance-mm "$CLEARANCE"
  if [[ "$MIN_HEIGHT" != 0 ]]; then
    runs+=("$RUNS/safeguards/$dir/clearance${CLEARANCE}_height$MIN_HEIGHT")
    names+=("clearance $CLEARANCE mm, objects above $MIN_HEIGHT mm")
    sim_trials "${runs[-1]}" --protocol "$proto" --safety-margin-px "$MARGIN" --clearance-mm "$CLEARANCE" \
      --min-object-height-mm "$MIN_HEIGHT"
  fi
  if [[ -n "$HAND_AWARE" ]]; then
    for c in 0 "$CLEARANCE"; do
      runs+=("$RUNS/safeguards/$dir/hand_aware_clearance$c")
      names+=("hand-aware model, clearance $c mm")
      CHECKPOINT=$HAND_AWARE METHODS="original original-sz" sim_trials "${runs[-1]}" --protocol "$proto" \
        --safety-margin-px "$MARGIN" --clearance-mm "$c"
    done
  fi
  title="Safeguards, $proto, $MODEL, safety margin $MARGIN px"
  for i in "${!runs[@]}"; do
    keep "${runs[$i]}" "safeguards_$dir" "$title" "${names[$i]}" "$i" "$base:original-sz"
  done
done
regenerate
