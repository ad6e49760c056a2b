#!/usr/bin/env bash
# ND-ACC (Table VIII), 10 pairs x 10 trials with the shipped model and AQP, without (the paper's Eq. 14) and with
# an 8 px safety margin around the hand: the runs are kept under docs/results/$MODEL/runs/ and
# scripts/results/regenerate.sh makes docs/results/$MODEL/nd_acc.md from them.
# Measured 8-10 s per trial per worker with GR-ConvNet (eight methods, two workers on 2 cores); GG-CNN is about
# 6x cheaper per frame. Settings: see scripts/results/_common.sh (SMALL=1: a tiny check).
source "$(dirname "$0")/_common.sh"
MARGINS_TITLE=$(echo ${MARGINS:-0 8} | sed "s/ / and /g")
order=0
for m in ${MARGINS:-0 8}; do   # MARGINS="8": one margin only
  sim_trials "$RUNS/nd_acc/margin$m" --protocol nd-acc --safety-margin-px "$m"
  keep "$RUNS/nd_acc/margin$m" nd_acc "ND-ACC, $MODEL, safety margin ${MARGINS_TITLE} px" "margin $m px" $order
  order=$((order + 1))
done
regenerate
