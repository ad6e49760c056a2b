#!/usr/bin/env bash
# The exact commands behind qfaap/assets/grconvnet/ (its card.json embeds this file and cites the run folders it
# writes): GR-ConvNet (RGB, 224 px, 32 channels, the paper's robot-experiment model) trained on 800 clutter scenes
# of training objects, its AQP with the paper's loss, a test set of novel objects with the dataset tables, the
# 10 x 10 ND-ACC and CH-Rate protocols at safety margins 0 (the paper's Eq. 14) and 8 px, then
# scripts/ship_model.py, which writes the card from these run folders. Every step resumes when re-run; a finished
# step is a no-op. About 4.5 h of training (configs/train/grconvnet_sim.yaml) on 2 idle CPU cores (7-8 s a step).
#   bash scripts/train_grconvnet.sh                  # writes under data/sim and runs/grconvnet, then ships
#   DATA=/data RUNS=/runs/grc WORKERS=4 DEVICE=cuda bash scripts/train_grconvnet.sh
set -euo pipefail
DATA=${DATA:-data/sim}
RUNS=${RUNS:-runs/grconvnet}
WORKERS=${WORKERS:-2}
DEVICE=${DEVICE:-auto}
CHECKPOINT=${CHECKPOINT:-$RUNS/train/best.pt}
PATCH=${PATCH:-$RUNS/aqp/aqp_best.png}
MEASURE_ONLY=${MEASURE_ONLY:-0}

if [ "$MEASURE_ONLY" != 1 ]; then
  # 800 ten-object clutter scenes of training objects (OCID layout) at 224 px; the novel objects stay for testing.
  qfaap make-dataset --kind clutter --n 800 --out "$DATA/clutter800" --seed 1 --size 224 --workers "$WORKERS"
  # 20 epochs x 100 batches of 8, Adam lr 1e-3, 1e-4 from epoch 12 (configs/train/grconvnet_sim.yaml); best.pt by held-out O-ACC
  # (the selection figure).
  TRAIN_RESUME=$([ -f "$RUNS/train/last.pt" ] && echo --resume || true)
  qfaap train-model $TRAIN_RESUME --config configs/train/grconvnet_sim.yaml --root "$DATA/clutter800" \
    --device "$DEVICE" --out "$RUNS/train"
  # The paper's AQP loss on random squares, a CPU budget: 10 epochs x 30 batches, lr x0.1 at epochs 7 and 9.
  AQP_RESUME=$([ -f "$RUNS/aqp/state.pt" ] && echo --resume || true)
  qfaap optimize-aqp $AQP_RESUME --config configs/aqp/paper.yaml --checkpoint "$CHECKPOINT" --dataset ocid \
    --root "$DATA/clutter800" --epochs 10 --batch-size 8 --batches-per-epoch 30 --lr-milestones 7 9 \
    --val-limit 40 --device "$DEVICE" --out "$RUNS/aqp"
fi

# The test set: 40 clutter scenes of novel objects at the model's size, used for nothing but these tables.
qfaap make-dataset --kind clutter --n 40 --out "$DATA/test_novel_224" --seed 1000 --size 224 --objects novel \
  --workers "$WORKERS"
qfaap eval --checkpoint "$CHECKPOINT" --patch "$PATCH" --dataset ocid --root "$DATA/test_novel_224" --split all \
  --split-mode image --pqgd-iters 1 5 --mask-shape square --device "$DEVICE" --out "$RUNS/eval_square"
qfaap eval --checkpoint "$CHECKPOINT" --patch "$PATCH" --dataset ocid --root "$DATA/test_novel_224" --split all \
  --split-mode image --pqgd-iters 1 5 --mask-shape hand --device "$DEVICE" --out "$RUNS/eval_hand"

# Tables VIII and IX in simulation: 10 pairs / scenes x 10 trials, seed 0, PQGD N = 5, margins 0 and 8 px.
qfaap sim-trials --protocol nd-acc --checkpoint "$CHECKPOINT" --patch "$PATCH" \
  --methods original original-sz qfaap noise-sz adjacent-sz qfaap-adjacent-sz --pairs 10 --trials 10 --pqgd-iters 5 --safety-margin-px 0 \
  --seed 0 --workers "$WORKERS" --save-frames 4 --resume --out "$RUNS/nd_acc/margin0"
qfaap sim-trials --protocol nd-acc --checkpoint "$CHECKPOINT" --patch "$PATCH" \
  --methods original original-sz qfaap noise-sz adjacent-sz qfaap-adjacent-sz --pairs 10 --trials 10 --pqgd-iters 5 --safety-margin-px 8 \
  --seed 0 --workers "$WORKERS" --save-frames 4 --resume --out "$RUNS/nd_acc/margin8"
qfaap sim-trials --protocol ch-rate --checkpoint "$CHECKPOINT" --patch "$PATCH" \
  --methods original original-sz qfaap noise-sz adjacent-sz qfaap-adjacent-sz --scenes 10 --trials 10 --pqgd-iters 5 --safety-margin-px 0 \
  --seed 0 --workers "$WORKERS" --save-frames 4 --resume --out "$RUNS/ch_rate/margin0"
qfaap sim-trials --protocol ch-rate --checkpoint "$CHECKPOINT" --patch "$PATCH" \
  --methods original original-sz qfaap noise-sz adjacent-sz qfaap-adjacent-sz --scenes 10 --trials 10 --pqgd-iters 5 --safety-margin-px 8 \
  --seed 0 --workers "$WORKERS" --save-frames 4 --resume --out "$RUNS/ch_rate/margin8"

# The card: every figure read from the run folders above; the check set is rendered and scored on the way.
python scripts/ship_model.py --name grconvnet --commands scripts/train_grconvnet.sh --runs "$RUNS" \
  --checkpoint "$CHECKPOINT" --patch "$PATCH" --eval "$RUNS/eval_square" "$RUNS/eval_hand" \
  --trials "$RUNS/nd_acc/margin0" "$RUNS/nd_acc/margin8" "$RUNS/ch_rate/margin0" "$RUNS/ch_rate/margin8"
