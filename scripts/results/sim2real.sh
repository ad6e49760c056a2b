#!/usr/bin/env bash
# The sim-to-real levers of the shipped default, measured on a cheap model with one training budget: each variant
# renders (or reuses) its training set, trains GR-ConvNet with 16 channels at 224 px, and is scored on real
# Cornell images pcd0130-pcd0149 (the development images no variant trains on) and on the novel-object test set
# of the simulator (40 clutter scenes, the shipped card's). Writes docs/results/sim2real/levers.{csv,md}; the
# per-image real outcomes go to docs/results/sim2real/real_dev.{csv,md}.
#   CORNELL [data/cornell]  pcd0100-pcd0149 of yoon-dongmin/Cornell-Dataset: pcd0100-pcd0129 may be trained on
#                           (the variants that mix real images), pcd0130-pcd0149 score every variant
#   DATA [data/sim]  RUNS [runs/results/sim2real]  WORKERS [2]
#   EPOCHS [6], BATCHES [100]: the budget of every variant (batches of 8)
#   VARIANTS [all]: the names below to run, e.g. VARIANTS="plain-rgbd dr-rgbd"
#   BASELINE [the shipped GR-ConvNet]: a checkpoint scored on the same real images for comparison (not a variant)
# Measured: 1.5-1.6 s per step on 2 CPU cores (fp32), about 16 min per variant.
# pcd0150-pcd0199 are the held-out test and are not scored here.
set -euo pipefail
CORNELL=${CORNELL:-data/cornell}
DATA=${DATA:-data/sim}
RUNS=${RUNS:-runs/results/sim2real}
WORKERS=${WORKERS:-2}
EPOCHS=${EPOCHS:-6}
BATCHES=${BATCHES:-100}
QFAAP=${QFAAP:-qfaap}
PYTHON=${PYTHON:-python}
OUT=docs/results/sim2real
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}

# name|training set (make-dataset flags after --out)|train-model flags beyond the shared ones|what it tests
VARIANT_TABLE=(
  "plain-rgbd|--kind single --n 800 --seed 1|--dataset cornell --modality rgbd|single objects, plain renders, RGB-D"
  "dr-rgbd|--kind single --n 800 --seed 1 --randomize cornell|--dataset cornell --modality rgbd|domain randomisation, RGB-D"
  "dr-rgb|--kind single --n 800 --seed 1 --randomize cornell|--dataset cornell --modality rgb|domain randomisation, RGB"
  "dr-rgbd-real|--kind single --n 800 --seed 1 --randomize cornell|--dataset cornell --modality rgbd --mix cornell:$DATA/cornell_0100-0129:8|domain randomisation, RGB-D, plus pcd0100-pcd0129 x 8"
  "dr-rgb-real|--kind single --n 800 --seed 1 --randomize cornell|--dataset cornell --modality rgb --mix cornell:$DATA/cornell_0100-0129:8|domain randomisation, RGB, plus pcd0100-pcd0129 x 8"
)

# pcd0100-pcd0129 as a folder of their own (links), for the variants that mix real images
mkdir -p "$DATA/cornell_0100-0129"
for i in $(seq 100 129); do
  for f in "$CORNELL"/pcd0"$i"*; do ln -sfn "$(realpath "$f")" "$DATA/cornell_0100-0129/$(basename "$f")"; done
done
$QFAAP make-dataset --kind clutter --n 40 --out "$DATA/test_novel_224" --seed 1000 --size 224 --objects novel \
  --workers "$WORKERS" --no-progress

for row in "${VARIANT_TABLE[@]}"; do
  IFS='|' read -r name render train what <<< "$row"
  [[ -n "${VARIANTS:-}" && " $VARIANTS " != *" $name "* ]] && continue
  set_name=$(echo "$render" | tr -d '-' | tr ' ' '_' | tr -s '_')
  # shellcheck disable=SC2086 # the flag lists are word lists on purpose
  $QFAAP make-dataset $render --size 224 --out "$DATA/train_$set_name" --workers "$WORKERS" --no-progress
  resume=$([ -f "$RUNS/$name/train/last.pt" ] && echo --resume || true)
  # shellcheck disable=SC2086
  $QFAAP train-model $resume --config configs/train/grconvnet_sim.yaml $train --root "$DATA/train_$set_name" \
    --channel-size 16 --epochs "$EPOCHS" --batches-per-epoch "$BATCHES" --lr-milestones "$((EPOCHS * 2 / 3))" \
    --max-eval-samples 40 --no-progress --out "$RUNS/$name/train"
  $QFAAP eval --checkpoint "$RUNS/$name/train/last.pt" --dataset ocid --root "$DATA/test_novel_224" --split all \
    --split-mode image --pqgd-iters 0 --no-noise --overlays 0 --no-progress --out "$RUNS/$name/eval_sim"
  printf '%s\n' "$what" > "$RUNS/$name/what.txt"
done

# every finished variant (this call's and earlier ones') is scored again, so the table always holds them all;
# the shipped default goes first, for comparison (not a variant: levers.py skips it)
checkpoints=("${BASELINE:-qfaap/shipped/assets/grconvnet/model.pt}")
for row in "${VARIANT_TABLE[@]}"; do
  name=${row%%|*}
  [[ -f "$RUNS/$name/what.txt" ]] && checkpoints+=("$RUNS/$name/train/last.pt")
done

mkdir -p "$OUT"
$PYTHON scripts/real_cornell.py --root "$CORNELL" --ids pcd0130 pcd0149 --checkpoint "${checkpoints[@]}" \
  --out "$OUT/real_dev.md"
$PYTHON scripts/results/levers.py collect --runs "$RUNS" --real "$OUT/real_dev.csv" --out "$OUT/levers.csv"
$PYTHON scripts/results/levers.py report --csv "$OUT/levers.csv" --out "$OUT/levers.md"
