#!/usr/bin/env bash
# The sim-to-real levers of the shipped default, each measured by one training run (cheap models share one budget):
# each variant renders (or reuses) its training set, trains GR-ConvNet at 224 px (16 channels from scratch, unless its row says
# otherwise), and is scored on real Cornell images pcd0130-pcd0149 (the development images no variant trains on), on
# the novel-object test set of the simulator (40 clutter scenes, the shipped card's) and on 160 validation scenes of
# training objects. Then blends of the shipped default with its fine-tuned copy (default-real) are made and scored
# the same way. Writes docs/results/sim2real/levers.{csv,md}; the per-image real outcomes go to
# docs/results/sim2real/real_dev.{csv,md}.
#   CORNELL [data/cornell]  pcd0100-pcd0149 of yoon-dongmin/Cornell-Dataset: pcd0100-pcd0129 may be trained on
#                           (the variants that mix real images), pcd0130-pcd0149 score every variant
#   DATA [data/sim]  RUNS [runs/results/sim2real]  WORKERS [2]
#   EPOCHS [6], BATCHES [100]: the budget of every variant (batches of 8) unless its row sets its own
#   DEFAULT [the shipped GR-ConvNet]: the checkpoint the fine-tuning variants start from
#   VARIANTS [all]: the names below to run, e.g. VARIANTS="plain-rgbd dr-rgbd"
#   BASELINE [the shipped GR-ConvNet]: a checkpoint scored on the same real images for comparison (not a variant)
#   BLENDS [0.3 0.5 0.7]: the weights of default-real in each blend
# Measured on 2 CPU cores (fp32): 1.5-1.6 s per step at 16 channels, about 16 min per variant; default-real (32
# channels) 4.9 s per step, 26 min; a blend seconds, its scoring about a minute.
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
DEFAULT=${DEFAULT:-qfaap/shipped/assets/grconvnet/model.pt}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}

# name|training set (make-dataset flags after --out; "-": none, the row's flags name its --root)|train-model flags
# beyond the shared ones (they come last and win)|what it tests
VARIANT_TABLE=(
  "plain-rgbd|--kind single --n 800 --seed 1|--dataset cornell --modality rgbd|single objects, plain renders, RGB-D"
  "dr-rgbd|--kind single --n 800 --seed 1 --randomize cornell|--dataset cornell --modality rgbd|domain randomisation, RGB-D"
  "dr-rgb|--kind single --n 800 --seed 1 --randomize cornell|--dataset cornell --modality rgb|domain randomisation, RGB"
  "dr-rgbd-real|--kind single --n 800 --seed 1 --randomize cornell|--dataset cornell --modality rgbd --mix cornell:$DATA/cornell_0100-0129:8|domain randomisation, RGB-D, plus pcd0100-pcd0129 x 8"
  "dr-rgb-real|--kind single --n 800 --seed 1 --randomize cornell|--dataset cornell --modality rgb --mix cornell:$DATA/cornell_0100-0129:8|domain randomisation, RGB, plus pcd0100-pcd0129 x 8"
  "real-only|-|--dataset cornell --modality rgb --root $DATA/cornell_0100-0129|pcd0100-pcd0129 only, no renders, RGB: what the real images alone give"
  "default-real|--kind clutter --n 800 --seed 1|--dataset ocid --modality rgb --channel-size 32 --init $DEFAULT --mix cornell:$DATA/cornell_0100-0129:24 --epochs 3 --lr 0.0003 --lr-milestones 2|the shipped default (32 channels) fine-tuned on its own clutter scenes plus pcd0100-pcd0129 x 24, 300 steps"
)

# pcd0100-pcd0129 as a folder of their own (links), for the variants that mix real images
source "$(dirname "$0")/_cornell_links.sh"
cornell_links "$CORNELL" "$DATA/cornell_0100-0129" 100 129
$QFAAP make-dataset --kind clutter --n 40 --out "$DATA/test_novel_224" --seed 1000 --size 224 --objects novel \
  --workers "$WORKERS" --no-progress
# validation scenes of training objects (the set docs/grconvnet-training.md chose the default's epoch on)
$QFAAP make-dataset --kind clutter --n 160 --out "$DATA/val_train_objects_160" --seed 3000 --size 224 \
  --objects train --workers "$WORKERS" --no-progress

for row in "${VARIANT_TABLE[@]}"; do
  IFS='|' read -r name render train what <<< "$row"
  [[ -n "${VARIANTS:-}" && " $VARIANTS " != *" $name "* ]] && continue
  set_name=$(echo "$render" | tr -d '-' | tr ' ' '_' | tr -s '_')
  # shellcheck disable=SC2086 # the flag lists are word lists on purpose
  if [[ "$render" != "-" ]]; then
    $QFAAP make-dataset $render --size 224 --out "$DATA/train_$set_name" --workers "$WORKERS" --no-progress
  fi
  resume=$([ -f "$RUNS/$name/train/last.pt" ] && echo --resume || true)
  # the variant's own flags come last, so they override the shared budget (argparse keeps the last value)
  # shellcheck disable=SC2086
  $QFAAP train-model $resume --config configs/train/grconvnet_sim.yaml --root "$DATA/train_$set_name" \
    --channel-size 16 --epochs "$EPOCHS" --batches-per-epoch "$BATCHES" --lr-milestones "$((EPOCHS * 2 / 3))" \
    --max-eval-samples 40 --no-progress $train --out "$RUNS/$name/train"
  printf '%s\n' "$what" > "$RUNS/$name/what.txt"
done

# Weight-space blends of the shipped default and default-real (scripts/blend_weights.py, WiSE-FT): no training;
# the real development images and the validation scenes are what may choose among them.
if [[ -f "$RUNS/default-real/what.txt" ]]; then
  for a in ${BLENDS:-0.3 0.5 0.7}; do
    mkdir -p "$RUNS/blend-$a/train"
    [[ -f "$RUNS/blend-$a/train/last.pt" ]] || $PYTHON scripts/blend_weights.py --base "$DEFAULT" \
      --tuned "$RUNS/default-real/train/last.pt" --alpha "$a" --out "$RUNS/blend-$a/train/last.pt"
    printf '%s\n' "default-real's weights x $a + the shipped default's x $(awk "BEGIN {print 1 - $a}"), no training" \
      > "$RUNS/blend-$a/what.txt"
  done
fi

# every finished variant and blend (this call's and earlier ones') is scored in the simulator (once) and on the real
# images (again), so the table always holds them all; the shipped default goes first, for comparison (not a variant:
# levers.py skips it)
checkpoints=("${BASELINE:-$DEFAULT}")
shopt -s nullglob
for what in "$RUNS"/*/what.txt; do
  run=$(dirname "$what")
  checkpoints+=("$run/train/last.pt")
  for set in eval_sim:test_novel_224 eval_val:val_train_objects_160; do
    [[ -f "$run/${set%%:*}/results.csv" ]] || $QFAAP eval --checkpoint "$run/train/last.pt" --dataset ocid \
      --root "$DATA/${set#*:}" --split all --split-mode image --pqgd-iters 0 --no-noise --overlays 0 --no-progress \
      --out "$run/${set%%:*}"
  done
done

mkdir -p "$OUT"
$PYTHON scripts/real_cornell.py --root "$CORNELL" --ids pcd0130 pcd0149 --checkpoint "${checkpoints[@]}" \
  --out "$OUT/real_dev.md"
$PYTHON scripts/results/levers.py collect --runs "$RUNS" --real "$OUT/real_dev.csv" --out "$OUT/levers.csv"
$PYTHON scripts/results/levers.py report --csv "$OUT/levers.csv" --out "$OUT/levers.md"
