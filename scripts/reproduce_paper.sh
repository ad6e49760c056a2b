#!/usr/bin/env bash
# The commands that produce the paper's Tables I-IX on the real datasets, for a user who has them and a GPU.
# Set CORNELL, JACQUARD and OCID to the dataset roots. train-model, optimize-aqp and sim-trials continue an
# interrupted run when re-run with --resume added.
# Expected run folders: runs/paper/train/<model>_<dataset>/, runs/paper/aqp/<model>_<dataset>/,
# runs/paper/eval/<model>_<dataset>/ (Tables I-VI: one results.md per model x dataset; Table VII: table7.md),
# runs/paper/nd-acc/ (Table VIII) and runs/paper/ch-rate/ (Table IX).
set -euo pipefail
CORNELL=${CORNELL:?set CORNELL to the Cornell root}
JACQUARD=${JACQUARD:?set JACQUARD to the Jacquard root}
OCID=${OCID:?set OCID to the OCID_grasp root}
DEVICE=${DEVICE:-cuda}
OUT=${OUT:-runs/paper}

qfaap prepare-cornell "$CORNELL"

declare -A ROOT=([cornell]=$CORNELL [jacquard]=$JACQUARD [ocid]=$OCID)
for model in ggcnn ggcnn2 grconvnet fcgnet se_resunet tf_grasp; do
  for dataset in cornell jacquard ocid; do
    name=${model}_${dataset}
    # O-ACC of the grasp network (the O-ACC column of Tables I-VI)
    qfaap train-model --config configs/train/$name.yaml --root "${ROOT[$dataset]}" --device "$DEVICE" \
      --out "$OUT/train/$name"
    # the AQP against the frozen network (paper settings: 50 epochs, lr 0.03, x0.1 at 30 and 40)
    qfaap optimize-aqp --config configs/aqp/paper.yaml --checkpoint "$OUT/train/$name/best.pt" \
      --device "$DEVICE" --out "$OUT/aqp/$name"
    # Tables I-VI (AQP vs AQP&PQGD with N=1) and Table VII (N = 1..10), Fig. 8 over epochs
    qfaap eval --config configs/eval/table7.yaml --checkpoint "$OUT/train/$name/best.pt" \
      --patch "$OUT/aqp/$name" --sweep-epochs --device "$DEVICE" --out "$OUT/eval/$name"
  done
done

# Tables VIII and IX in simulation (the paper ran them on a real UF850 with GR-ConvNet trained on Cornell)
MODEL="$OUT/train/grconvnet_cornell/best.pt"
PATCH="$OUT/aqp/grconvnet_cornell/aqp_best.png"
qfaap sim-trials --config configs/sim/nd-acc.yaml --checkpoint "$MODEL" --patch "$PATCH" \
  --methods original original-sz qfaap noise-sz --device "$DEVICE" --out "$OUT/nd-acc"
qfaap sim-trials --config configs/sim/ch-rate.yaml --checkpoint "$MODEL" --patch "$PATCH" \
  --methods original original-sz qfaap noise-sz --device "$DEVICE" --out "$OUT/ch-rate"
