#!/usr/bin/env bash
# The exact commands that made the shipped default (qfaap/assets/): GG-CNN (RGB, 216 px) trained on the
# simulator's clutter scenes, and its AQP with the paper's loss. About 1.5 hours on 2 CPU cores.
#   bash scripts/train_default.sh            # writes under data/sim and runs/default, then ships
set -euo pipefail
DATA=${DATA:-data/sim}
RUNS=${RUNS:-runs/default}

# 400 ten-object clutter scenes of training objects (OCID layout), rendered at 224 px; the loader resizes to 216.
qfaap make-dataset --kind clutter --n 400 --out "$DATA/clutter" --seed 1 --size 224 --workers 1
# 20 epochs x 60 batches of 8 (configs/train/default_sim.yaml); best.pt by held-out O-ACC.
qfaap train-model --config configs/train/default_sim.yaml --root "$DATA/clutter" --out "$RUNS/train"
# The paper's AQP loss on random squares, a CPU budget: 10 epochs x 30 batches, lr x0.1 at epochs 7 and 9.
qfaap optimize-aqp --config configs/aqp/paper.yaml --checkpoint "$RUNS/train/best.pt" --dataset ocid \
  --root "$DATA/clutter" --epochs 10 --batch-size 8 --batches-per-epoch 30 --lr-milestones 7 9 \
  --val-limit 40 --device cpu --threads 1 --out "$RUNS/aqp"
# A fresh held-out test set: 40 clutter scenes of novel objects at the model's size, then the tables.
qfaap make-dataset --kind clutter --n 40 --out "$DATA/test_novel" --seed 1000 --size 216 --objects novel --workers 2
for shape in square hand; do
  qfaap eval --checkpoint "$RUNS/train/best.pt" --patch "$RUNS/aqp/aqp_best.png" --dataset ocid \
    --root "$DATA/test_novel" --split all --split-mode image --pqgd-iters 1 5 --mask-shape $shape \
    --out "$RUNS/eval_$shape"
done
qfaap sim-trials --protocol nd-acc --checkpoint "$RUNS/train/best.pt" --patch "$RUNS/aqp/aqp_best.png" \
  --methods original original-sz qfaap noise-sz --pairs 10 --trials 2 --workers 1 --out "$RUNS/nd-acc"
qfaap sim-trials --protocol ch-rate --checkpoint "$RUNS/train/best.pt" --patch "$RUNS/aqp/aqp_best.png" \
  --methods original original-sz qfaap noise-sz --scenes 3 --trials 2 --workers 1 --out "$RUNS/ch-rate"
python scripts/ship_default.py --checkpoint "$RUNS/train/best.pt" --patch "$RUNS/aqp/aqp_best.png" \
  --eval "$RUNS/eval_square/results.csv" "$RUNS/eval_hand/results.csv" \
  --trials "$RUNS/nd-acc" "$RUNS/ch-rate" --commands scripts/train_default.sh
