#!/usr/bin/env bash
# CH-Rate (Table IX) and lift, 10 clutter scenes of 10 objects x 10 trials with the shipped model and AQP, without
# and with an 8 px safety margin: the runs are kept under docs/results/$MODEL/runs/ and
# scripts/results/regenerate.sh makes docs/results/$MODEL/ch_rate.md. CH-Rate and lift count executed grasps; the
# grasps not executed (no grasp, no depth, unreachable) have their own columns.
# Measured 25-40 s per trial per worker with GR-ConvNet (eight methods, each executed in a freshly built scene, two
# workers on 2 cores). Settings: see scripts/results/_common.sh (SMALL=1: a tiny check).
source "$(dirname "$0")/_common.sh"
MARGINS_TITLE=$(echo ${MARGINS:-0 8} | sed "s/ / and /g")
order=0
for m in ${MARGINS:-0 8}; do   # MARGINS="8": one margin only
  sim_trials "$RUNS/ch_rate/margin$m" --protocol ch-rate --safety-margin-px "$m"
  keep "$RUNS/ch_rate/margin$m" ch_rate "CH-Rate and lift, $MODEL, safety margin ${MARGINS_TITLE} px" "margin $m px" $order
  order=$((order + 1))
done
regenerate
