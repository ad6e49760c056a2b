#!/usr/bin/env bash
# The exact commands behind qfaap/shipped/assets/grconvnet-real/ (its card.json embeds this file): the model for a real
# camera (issue 37). It is the recipe that cross-validated best over the 50 development images pcd0100-pcd0149
# (default-rgbd-height in docs/results/sim2real/levers_kfold.md: 33/50 = 66 % exact on the images each fold did not
# train on, 70 % on the simulator's novel objects), now trained on all 50: the shipped GR-ConvNet widened to RGB-D
# (its depth filters start at zero, so it begins as the RGB model), with the height depth (above the table fitted to
# each crop, qfaap/models/depth.py), fine-tuned for 300 steps at lr 3e-4 on its 800 clutter scenes plus the 50 real
# images x 24, any-angle turns. Then its hand-ring AQP, the novel-object tables, and the card, whose real figures
# include the held-out pcd0150-pcd0199, scored once, here. Every step resumes when re-run; a finished step is a
# no-op. On 2 idle CPU cores (fp32): about 35 min of training (6.5 s a step), 30-40 min for the AQP.
#   bash scripts/train_grconvnet_real.sh            # writes under data/sim and runs/grconvnet-real, then ships
#   CORNELL=/data/cornell DEVICE=cuda bash scripts/train_grconvnet_real.sh
set -euo pipefail
DATA=${DATA:-data/sim}
RUNS=${RUNS:-runs/grconvnet-real}
WORKERS=${WORKERS:-2}
DEVICE=${DEVICE:-auto}
# a flat folder of yoon-dongmin/Cornell-Dataset's files holding pcd0100-pcd0199
CORNELL=${CORNELL:-data/cornell}
CORNELL_TEST=${CORNELL_TEST:-data/cornell_test}
SHARED=${SHARED:-../shared/data/real-samples}
# The final step, as in every fold of the cross-validation (nothing here selects by epoch).
CHECKPOINT=${CHECKPOINT:-$RUNS/train/last.pt}
PATCH=${PATCH:-$RUNS/aqp_hand_ring/aqp_best.png}
MEASURE_ONLY=${MEASURE_ONLY:-0}

source "$(dirname "$0")/results/_cornell_links.sh"
# training: every development image; the card's held-out test: pcd0150-pcd0199, which nothing above trains on
cornell_links "$CORNELL" "$DATA/cornell_0100-0149" 100 149
cornell_links "$CORNELL" "$CORNELL_TEST" 150 199

if [ "$MEASURE_ONLY" != 1 ]; then
  # the shipped default's 800 clutter scenes (scripts/train_grconvnet.sh renders the same with the same flags)
  qfaap make-dataset --kind clutter --n 800 --out "$DATA/clutter800" --seed 1 --size 224 --workers "$WORKERS"
  TRAIN_RESUME=$([ -f "$RUNS/train/last.pt" ] && echo --resume || true)
  qfaap train-model $TRAIN_RESUME --config configs/train/grconvnet_sim.yaml --root "$DATA/clutter800" \
    --dataset ocid --channel-size 32 --init qfaap/shipped/assets/grconvnet/model.pt --epochs 3 \
    --batches-per-epoch 100 --lr 0.0003 --lr-milestones 2 --modality rgbd --depth-kind height --rotation any \
    --mix cornell:"$DATA/cornell_0100-0149":24 --mix-split all --max-eval-samples 40 --device "$DEVICE" \
    --out "$RUNS/train"
  # the AQP exactly as the default's (scripts/train_grconvnet.sh), against this model
  AQP_RESUME=$([ -f "$RUNS/aqp_hand_ring/state.pt" ] && echo --resume || true)
  qfaap optimize-aqp $AQP_RESUME --config configs/aqp/hand-ring.yaml --ring-px 32 --checkpoint "$CHECKPOINT" \
    --dataset ocid --root "$DATA/clutter800" --epochs 10 --batch-size 8 --batches-per-epoch 30 --lr-milestones 7 9 \
    --val-limit 40 --device "$DEVICE" --out "$RUNS/aqp_hand_ring"
fi

# The simulator's novel-object test set (the default's), used for nothing but these tables.
qfaap make-dataset --kind clutter --n 40 --out "$DATA/test_novel_224" --seed 1000 --size 224 --objects novel \
  --workers "$WORKERS"
qfaap eval --checkpoint "$CHECKPOINT" --patch "$PATCH" --dataset ocid --root "$DATA/test_novel_224" --split all \
  --split-mode image --pqgd-iters 1 5 --mask-shape square --device "$DEVICE" --out "$RUNS/eval_hand_ring_square"
qfaap eval --checkpoint "$CHECKPOINT" --patch "$PATCH" --dataset ocid --root "$DATA/test_novel_224" --split all \
  --split-mode image --pqgd-iters 1 5 --mask-shape hand --device "$DEVICE" --out "$RUNS/eval_hand_ring_hand"

python scripts/ship_model.py --name grconvnet-real --commands scripts/train_grconvnet_real.sh --runs "$RUNS" \
  --checkpoint "$CHECKPOINT" --patch "$PATCH" --eval "$RUNS/eval_hand_ring_square" "$RUNS/eval_hand_ring_hand" \
  --real cornell-10="$SHARED/cornell-10" held-out="$CORNELL_TEST" \
  --note "For real cameras. Trained on the real Cornell images pcd0100-pcd0149 (all 50 development images, x 24 beside 800 clutter renders), so its cornell-10 figure (pcd0100-pcd0109 among them) is on training images; pcd0150-pcd0199 trained, tuned or selected nothing and were scored once, at shipping. The recipe was chosen by 2-fold cross-validation over pcd0100-pcd0149 (docs/results/sim2real/levers_kfold.md: 66 % exact, under the 80 % goal). Depth is the height above the table fitted to each crop, so it takes depth in metres from any camera pose. The simulator's tables are the default's (grconvnet); this card's trials were not run."
