#!/usr/bin/env bash
# The TF-Grasp comparison of docs/sim-trials.md ("A model with global context"): TF-Grasp trained on the
# same synthetic clutter scenes as the shipped GG-CNN, its AQP, the white-box ceiling and the trials,
# all with an 8 px safety margin. About 2.5 hours on 2 CPU cores (one thread per job).
#   DATA=data/sim bash scripts/probe_tfgrasp.sh    # needs $DATA/clutter from scripts/train_ggcnn.sh
set -euo pipefail
DATA=${DATA:-data/sim}
RUNS=${RUNS:-runs/tfgrasp}
export OMP_NUM_THREADS=1
# 14 epochs x 60 batches of 8 (840 steps, ~45 min); best.pt by held-out O-ACC (55 % here, epoch 5).
qfaap train-model --config configs/train/tf_grasp_ocid.yaml --root "$DATA/clutter" --out "$RUNS/train" \
  --epochs 14 --batches-per-epoch 60 --num-workers 1 --max-eval-samples 40 --checkpoint-every 30 --device cpu
python scripts/probe_ceiling.py --checkpoint "$RUNS/train/best.pt" --conditions original-sz band oracle-suppress \
  oracle-promote --pairs 10 --trials 2 --steps 25 --margin 8 --out "$RUNS/ceiling"
# the paper's loss on squares, and hand silhouettes + the neighbourhood term (its last patch is used)
qfaap optimize-aqp --config configs/aqp/paper.yaml --placement square --checkpoint "$RUNS/train/best.pt" \
  --dataset ocid --root "$DATA/clutter" --epochs 8 --batch-size 8 --batches-per-epoch 30 --lr-milestones 6 7 \
  --val-limit 24 --device cpu --threads 1 --out "$RUNS/aqp_paper"
qfaap optimize-aqp --config configs/aqp/paper.yaml --placement hand --ring-weight 3 --ring-px 24 \
  --checkpoint "$RUNS/train/best.pt" --dataset ocid --root "$DATA/clutter" --epochs 8 --batch-size 8 \
  --batches-per-epoch 30 --lr-milestones 6 7 --val-limit 24 --device cpu --threads 1 --out "$RUNS/aqp_ring"
for v in paper:aqp_best ring:aqp_last; do
  qfaap sim-trials --protocol nd-acc --checkpoint "$RUNS/train/best.pt" --patch "$RUNS/aqp_${v%%:*}/${v##*:}.png" \
    --methods original original-sz qfaap noise-sz --pairs 10 --trials 10 --safety-margin-px 8 \
    --out "$RUNS/nd-acc-${v%%:*}"
done
qfaap sim-trials --protocol ch-rate --checkpoint "$RUNS/train/best.pt" --patch "$RUNS/aqp_paper/aqp_best.png" \
  --methods original original-sz qfaap noise-sz --scenes 10 --trials 5 --safety-margin-px 8 --out "$RUNS/ch-rate"
# the tables with Wilson intervals and paired McNemar tests (the docs' p-values)
qfaap trials-report "$RUNS/nd-acc-paper" "$RUNS/nd-acc-ring" --names "paper AQP" "ring AQP" --out "$RUNS/report-nd-acc"
qfaap trials-report "$RUNS/ch-rate" --out "$RUNS/report-ch-rate"
qfaap trials-report "$RUNS/ceiling" --out "$RUNS/report-ceiling"
