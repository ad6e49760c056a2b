#!/usr/bin/env bash
# CH-Rate (Table IX) and lift, 10 clutter scenes of 10 objects x 10 trials with the shipped model and AQP,
# without and with an 8 px safety margin, side by side: docs/results/ch_rate.md. CH-Rate and lift count
# executed grasps; the grasps not executed (no grasp, no depth, unreachable) have their own columns.
# Measured 23-45 s per trial (six grasps executed, one worker, 2-3 jobs on 2 cores). Settings: see scripts/results/_common.sh (SMALL=1: a tiny check).
source "$(dirname "$0")/_common.sh"
runs=() names=()
MARGINS_TITLE=$(echo ${MARGINS:-0 8} | sed "s/ / and /g")
for m in ${MARGINS:-0 8}; do   # MARGINS="8": one margin only
  runs+=("$RUNS/ch_rate/margin$m") names+=("margin $m px")
  sim_trials "$RUNS/ch_rate/margin$m" --protocol ch-rate --safety-margin-px "$m"
done
publish ch_rate "CH-Rate and lift, $MODEL, safety margin ${MARGINS_TITLE} px" "${runs[@]}" --names "${names[@]}"
