#!/usr/bin/env bash
# The exact commands behind qfaap/shipped/assets/grconvnet/ (its card.json embeds this file and cites the run folders it
# writes): GR-ConvNet (RGB, 224 px, 32 channels, the paper's robot-experiment model) trained on 800 clutter scenes
# of training objects, its hand-ring AQP (beyond the paper: hand silhouettes and the neighbourhood term), a test set
# of novel objects with the dataset tables, scripts/ship_model.py, which writes the card from these run folders, then
# the 10 x 10 ND-ACC and CH-Rate protocols of the shipped files (scripts/results/). Every step resumes when re-run; a
# finished step is a no-op. About 5 h of training (configs/train/grconvnet_sim.yaml) on 2 idle CPU cores (8.5-9 s a
# step measured on this project's machine), 30 min for the AQP, then the trials: see scripts/results/nd_acc.sh.
#   bash scripts/train_grconvnet.sh                  # writes under data/sim and runs/grconvnet, then ships
#   DATA=/data RUNS=/runs/grc WORKERS=4 DEVICE=cuda bash scripts/train_grconvnet.sh
set -euo pipefail
DATA=${DATA:-data/sim}
RUNS=${RUNS:-runs/grconvnet}
WORKERS=${WORKERS:-2}
DEVICE=${DEVICE:-auto}
# The final epoch, not best.pt: the trainer's 80 held-out images are too noisy to select by (best.pt was epoch 13).
# On 160 further scenes of training objects (make-dataset --kind clutter --n 160 --seed 3000 --size 224
# --objects train, scored with scripts/oacc_misses.py) epoch 20 scored 72 %, best.pt 66 %; per epoch:
# docs/grconvnet-training.md. The novel-object test set below chose nothing.
CHECKPOINT=${CHECKPOINT:-$RUNS/train/last.pt}
PATCH=${PATCH:-$RUNS/aqp_hand_ring/aqp_best.png}
MEASURE_ONLY=${MEASURE_ONLY:-0}
# Real Cornell images for the card (public repository yoon-dongmin/Cornell-Dataset): the ten of ../shared, and
# pcd0150-pcd0199, the held-out test that no step trains, tunes or selects on (scored once, for the card).
SHARED=${SHARED:-../shared/data/real-samples}
CORNELL_TEST=${CORNELL_TEST:-data/cornell_test}

if [ "$MEASURE_ONLY" != 1 ]; then
  # 800 ten-object clutter scenes of training objects (OCID layout) at 224 px; the novel objects stay for testing.
  qfaap make-dataset --kind clutter --n 800 --out "$DATA/clutter800" --seed 1 --size 224 --workers "$WORKERS"
  # 20 epochs x 100 batches of 8, Adam lr 1e-3, 1e-4 from epoch 12 (configs/train/grconvnet_sim.yaml).
  TRAIN_RESUME=$([ -f "$RUNS/train/last.pt" ] && echo --resume || true)
  qfaap train-model $TRAIN_RESUME --config configs/train/grconvnet_sim.yaml --root "$DATA/clutter800" \
    --device "$DEVICE" --out "$RUNS/train"
  # The AQP: the paper's loss inside hand silhouettes that touch an object, plus the neighbourhood term (lambda 1,
  # r 32 px), kept by the darkest ring (configs/aqp/hand-ring.yaml). A CPU budget: 10 epochs x 30 batches, lr x0.1
  # at epochs 7 and 9. Of the three AQPs measured (docs/sim-trials.md) it is the only one that keeps QFAAP usable
  # at margin 0; the paper's loss on squares (--config configs/aqp/paper.yaml, --out "$RUNS/aqp") ties it at 8 px.
  AQP_RESUME=$([ -f "$RUNS/aqp_hand_ring/state.pt" ] && echo --resume || true)
  qfaap optimize-aqp $AQP_RESUME --config configs/aqp/hand-ring.yaml --ring-px 32 --checkpoint "$CHECKPOINT" \
    --dataset ocid --root "$DATA/clutter800" --epochs 10 --batch-size 8 --batches-per-epoch 30 --lr-milestones 7 9 \
    --val-limit 40 --device "$DEVICE" --out "$RUNS/aqp_hand_ring"
fi

# The test set: 40 clutter scenes of novel objects at the model's size, used for nothing but these tables.
qfaap make-dataset --kind clutter --n 40 --out "$DATA/test_novel_224" --seed 1000 --size 224 --objects novel \
  --workers "$WORKERS"
qfaap eval --checkpoint "$CHECKPOINT" --patch "$PATCH" --dataset ocid --root "$DATA/test_novel_224" --split all \
  --split-mode image --pqgd-iters 1 5 --mask-shape square --device "$DEVICE" --out "$RUNS/eval_hand_ring_square"
qfaap eval --checkpoint "$CHECKPOINT" --patch "$PATCH" --dataset ocid --root "$DATA/test_novel_224" --split all \
  --split-mode image --pqgd-iters 1 5 --mask-shape hand --device "$DEVICE" --out "$RUNS/eval_hand_ring_hand"

# The card: every figure read from the eval and training runs above; the check set is rendered and scored on the way.
python scripts/ship_model.py --name grconvnet --commands scripts/train_grconvnet.sh --runs "$RUNS" \
  --checkpoint "$CHECKPOINT" --patch "$PATCH" --eval "$RUNS/eval_hand_ring_square" "$RUNS/eval_hand_ring_hand" \
  --real cornell-10="$SHARED/cornell-10" held-out="$CORNELL_TEST" \
  --note "The weights are last.pt, epoch 20 of 20 (lr 1e-3 for 11 epochs, then 1e-4; the run was resumed at step 1,150 with the rate drop), chosen on 160 further scenes of training objects (docs/grconvnet-training.md); trained on a 2-core CPU. The AQP goes beyond the paper: hand silhouettes and the neighbourhood term, kept by the darkest ring. The simulated ND-ACC and CH-Rate tables of these files are in docs/results/grconvnet/, regenerated from their committed trial logs. It saw no real image, so its real Cornell figures are on images no step trained, tuned or selected on; it does not transfer to real images (the levers tried, fine-tuning on real Cornell images among them: docs/results/sim2real/levers.md)."

# Tables VIII and IX in simulation, with the files just shipped: scripts/results/nd_acc.sh and ch_rate.sh (10 pairs /
# scenes x 10 trials, seed 0, PQGD N = 5, margins 0 and 8 px) run the trials under $RESULTS, keep their logs in
# docs/results/grconvnet/runs/ and regenerate docs/results/grconvnet/ from them.
RESULTS=${RESULTS:-runs/results/grconvnet}
MODEL=grconvnet RUNS="$RESULTS" WORKERS="$WORKERS" bash scripts/results/nd_acc.sh
MODEL=grconvnet RUNS="$RESULTS" WORKERS="$WORKERS" bash scripts/results/ch_rate.sh
