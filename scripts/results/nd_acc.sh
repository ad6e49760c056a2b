#!/usr/bin/env bash
# ND-ACC (Table VIII), 10 pairs x 10 trials with the shipped model and AQP, without (the paper's Eq. 14)
# and with an 8 px safety margin around the hand, side by side: docs/results/nd_acc.md.
# Measured 1.2-2.3 s per trial (six methods, one worker, 2-3 jobs on 2 cores). Settings: see scripts/results/_common.sh (SMALL=1: a tiny check).
source "$(dirname "$0")/_common.sh"
runs=() names=()
MARGINS_TITLE=$(echo ${MARGINS:-0 8} | sed "s/ / and /g")
for m in ${MARGINS:-0 8}; do   # MARGINS="8": one margin only
  runs+=("$RUNS/nd_acc/margin$m") names+=("margin $m px")
  sim_trials "$RUNS/nd_acc/margin$m" --protocol nd-acc --safety-margin-px "$m"
done
publish nd_acc "ND-ACC, $MODEL, safety margin ${MARGINS_TITLE} px" "${runs[@]}" --names "${names[@]}"
