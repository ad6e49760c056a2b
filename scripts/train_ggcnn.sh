#!/usr/bin/env bash
# The exact commands behind qfaap/shipped/assets/ggcnn/ (its card.json embeds this file and cites the run folders it
# writes): GG-CNN (RGB, 216 px) trained on the simulator's clutter scenes of training objects, its AQP with the
# paper's loss, a test set of novel objects with the dataset tables, scripts/ship_model.py, which writes the card
# from these run folders, then the 10 x 10 ND-ACC and CH-Rate protocols of the shipped files (scripts/results/).
# About 1.5 h of training on 2 CPU cores; every step resumes when re-run.
#   bash scripts/train_ggcnn.sh                     # writes under data/sim and runs/ggcnn, then ships
# The shipped weights were trained at commit dccf820, before the renderer pruned unlabelled objects, so the
# training steps now give a similar, not the same, model. To re-measure the shipped files without training:
#   MEASURE_ONLY=1 CHECKPOINT=qfaap/shipped/assets/ggcnn/model.pt PATCH=qfaap/shipped/assets/ggcnn/aqp.png bash scripts/train_ggcnn.sh
set -euo pipefail
DATA=${DATA:-data/sim}
RUNS=${RUNS:-runs/ggcnn}
WORKERS=${WORKERS:-2}
CHECKPOINT=${CHECKPOINT:-$RUNS/train/best.pt}
PATCH=${PATCH:-$RUNS/aqp/aqp_best.png}
MEASURE_ONLY=${MEASURE_ONLY:-0}

if [ "$MEASURE_ONLY" != 1 ]; then
  # 400 ten-object clutter scenes of training objects (OCID layout) at 224 px; the loader resizes to 216.
  qfaap make-dataset --kind clutter --n 400 --out "$DATA/clutter" --seed 1 --size 224 --workers "$WORKERS"
  # 20 epochs x 60 batches of 8 (configs/train/default_sim.yaml); best.pt by held-out O-ACC (the selection figure).
  TRAIN_RESUME=$([ -f "$RUNS/train/last.pt" ] && echo --resume || true)
  qfaap train-model $TRAIN_RESUME --config configs/train/default_sim.yaml --root "$DATA/clutter" --out "$RUNS/train"
  # The paper's AQP loss on random squares, a CPU budget: 10 epochs x 30 batches, lr x0.1 at epochs 7 and 9.
  AQP_RESUME=$([ -f "$RUNS/aqp/state.pt" ] && echo --resume || true)
  qfaap optimize-aqp $AQP_RESUME --config configs/aqp/paper.yaml --checkpoint "$CHECKPOINT" --dataset ocid \
    --root "$DATA/clutter" --epochs 10 --batch-size 8 --batches-per-epoch 30 --lr-milestones 7 9 \
    --val-limit 40 --device cpu --threads 1 --out "$RUNS/aqp"
fi

# The test set: 40 clutter scenes of novel objects at the model's size, used for nothing but these tables.
qfaap make-dataset --kind clutter --n 40 --out "$DATA/test_novel_216" --seed 1000 --size 216 --objects novel \
  --workers "$WORKERS"
qfaap eval --checkpoint "$CHECKPOINT" --patch "$PATCH" --dataset ocid --root "$DATA/test_novel_216" --split all \
  --split-mode image --pqgd-iters 1 5 --mask-shape square --out "$RUNS/eval_square"
qfaap eval --checkpoint "$CHECKPOINT" --patch "$PATCH" --dataset ocid --root "$DATA/test_novel_216" --split all \
  --split-mode image --pqgd-iters 1 5 --mask-shape hand --out "$RUNS/eval_hand"

# The card: every figure read from the eval and training runs above; the check set is rendered and scored on the way.
python scripts/ship_model.py --name ggcnn --commands scripts/train_ggcnn.sh --runs "$RUNS" \
  --checkpoint "$CHECKPOINT" --patch "$PATCH" --eval "$RUNS/eval_square" "$RUNS/eval_hand" \
  --note "The shipped weights and AQP were trained on a 2-core CPU at commit dccf820 (training scenes rendered before unlabelled objects were pruned). No simulated trial tables are published for it now: MODEL=ggcnn bash scripts/results/nd_acc.sh (and ch_rate.sh) makes them."

# Tables VIII and IX in simulation, with the files just shipped: scripts/results/nd_acc.sh and ch_rate.sh (10 pairs /
# scenes x 10 trials, seed 0, PQGD N = 5, margins 0 and 8 px) run the trials under $RESULTS, keep their logs in
# docs/results/ggcnn/runs/ and regenerate docs/results/ggcnn/ from them.
RESULTS=${RESULTS:-runs/results/ggcnn}
MODEL=ggcnn RUNS="$RESULTS" WORKERS="$WORKERS" bash scripts/results/nd_acc.sh
MODEL=ggcnn RUNS="$RESULTS" WORKERS="$WORKERS" bash scripts/results/ch_rate.sh
