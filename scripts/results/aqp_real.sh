#!/usr/bin/env bash
# An AQP optimised against the GR-ConvNet authors' published Cornell model (converted by qfaap import-weights) on
# real Cornell images, scored on the held-out ones: docs/results/real/aqp_cornell.md (with the paper's rows).
#   CORNELL [data/cornell]            a Cornell folder holding pcd0100-pcd0149, the AQP's training images
#                                     (image-wise 90/10: 45 train, 5 val), linked by id into $RUNS/cornell_0100-0149
#   CORNELL_TEST [$CORNELL]           a Cornell folder holding pcd0150-pcd0199, the held-out images, scored once
#                                     here, linked by id into $RUNS/cornell_0150-0199 (so no other image enters)
#   SHARED [../shared/data/real-samples], RUNS [runs/results]
# The converted model trained on a random 90 % of Cornell (cornell-randsplit-...), about 45 of pcd0150-pcd0199
# among them: its O-ACC there is not a held-out figure (the AQP's Q-ACC is).
# The paper's schedule (AMSGrad 0.03, x0.1 at epochs 30 and 40, 50 epochs of batch 8; configs/aqp/paper.yaml):
# 50 epochs of 6 batches, the 45 training images a pass, 300 steps (the paper's epochs have about 100 batches on
# Cornell's 797 training images). 12.9 min measured on 2 CPU threads (the machine busy with one other job).
source "$(dirname "$0")/_real.sh"
source "$(dirname "$0")/_cornell_links.sh"
CORNELL_TEST=${CORNELL_TEST:-$CORNELL}
cornell_links "$CORNELL" "$RUNS/cornell_0100-0149" 100 149
cornell_links "$CORNELL_TEST" "$RUNS/cornell_0150-0199" 150 199
[ -f "$CKPT" ] || convert_published
AQP_RESUME=$([ -f "$RUNS/aqp_real/state.pt" ] && echo --resume || true)
$QFAAP optimize-aqp $AQP_RESUME --config configs/aqp/paper.yaml --checkpoint "$CKPT" --dataset cornell \
  --root "$RUNS/cornell_0100-0149" --split-mode image --epochs 50 --batches-per-epoch 100 --batch-size 8 --val-limit 5 \
  --threads 2 --out "$RUNS/aqp_real"
for protocol in exact reference; do
  $QFAAP eval --checkpoint "$CKPT" --patch "$RUNS/aqp_real" --dataset cornell --root "$RUNS/cornell_0150-0199" --split all \
    --pqgd-iters 1 5 --mask-shape square --o-acc-protocol $protocol --threads 2 --no-progress \
    --out "$RUNS/eval_real_$protocol"
  mkdir -p "$OUT/aqp_eval_$protocol"
  cp "$RUNS/eval_real_$protocol/results.csv" "$RUNS/eval_real_$protocol/results.md" "$OUT/aqp_eval_$protocol/"
done
cp "$RUNS/aqp_real/metrics.csv" "$OUT/aqp_metrics.csv"
$PYTHON scripts/results/aqp_report.py --out $OUT/aqp_cornell.md
