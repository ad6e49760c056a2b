#!/usr/bin/env bash
# ND-ACC (Table VIII), 10 pairs x 10 trials with the shipped model and AQP, without (the paper's Eq. 14)
# and with an 8 px safety margin around the hand, side by side: docs/results/nd_acc.md.
# About 1 s per trial on 2 CPU cores. Settings: see scripts/results/_common.sh (SMALL=1: a tiny check).
source "$(dirname "$0")/_common.sh"
for m in 0 8; do
  sim_trials "$RUNS/nd_acc/margin$m" --protocol nd-acc --safety-margin-px "$m"
done
publish nd_acc "ND-ACC, $MODEL, safety margin 0 and 8 px" \
  "$RUNS/nd_acc/margin0" "$RUNS/nd_acc/margin8" --names "margin 0 px" "margin 8 px"
