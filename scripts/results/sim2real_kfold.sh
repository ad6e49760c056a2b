#!/usr/bin/env bash
# The sim-to-real levers again with the shared depth (issue 37), each measured by 2-fold cross-validation over every
# development image: a variant trains once with pcd0100-pcd0124 and once with pcd0125-pcd0149 (fold A, fold B; each
# beside its simulator images) and each model is scored on the 25 development images it did not train on, so the real
# O-ACC counts all of pcd0100-pcd0149 once. A variant that trains on no real image (no REAL in its flags) trains once
# (fold "all") and is scored on all 50. Each model is also scored on the simulator's 40 novel-object clutter scenes
# (the shipped card's) and 160 validation scenes of training objects. Writes docs/results/sim2real/levers_kfold.{csv,md}
# and the per-image outcomes real_kfold_{A,B,all}.{csv,md}.
#   CORNELL [data/cornell]  pcd0100-pcd0149 of yoon-dongmin/Cornell-Dataset (pcd0150-pcd0199 are the held-out test:
#                           never scored here)
#   DATA [data/sim]  RUNS [runs/results/sim2real_kfold]  OUT [docs/results/sim2real]: the tables  WORKERS [2]
#   DEFAULT [the shipped GR-ConvNet]: the checkpoint the fine-tuning variants start from
#   VARIANTS [all]: the names below to run, e.g. VARIANTS="default-rgbd-height"
#   FOLDS [A B all]: the folds to train (a cross-validated variant's row needs A and B)
#   BLENDS [0.5 0.7]: the weights of default-rgbd-height in its blends with the default ("": none)
#   REAL@K in a variant's flags: the fold's first K training images alone (the real-count curve's variants)
#   REAL_TAG [""]: a suffix of the per-image files (real_kfold_A$REAL_TAG.md), so a run of one new variant leaves
#                  the earlier ones as they are; the table keeps its rows of variants with no folder under RUNS
# Measured on 2 CPU cores (fp32): a 32-channel fine-tune 6.7 s per step (300 steps, about 36 min per fold with its
# scoring); a 16-channel run from scratch 1.5-2 s per step (600 steps, 16-20 min); a blend
# seconds, its scoring about 2 min. Under bf16 autocast on 2 cores with AVX-512-BF16 the fine-tune takes about 2 s per
# step (10-11 min per fold with its scoring; a 3x3 mosaic source costs little more).
set -euo pipefail
CORNELL=${CORNELL:-data/cornell}
DATA=${DATA:-data/sim}
RUNS=${RUNS:-runs/results/sim2real_kfold}
WORKERS=${WORKERS:-2}
QFAAP=${QFAAP:-qfaap}
PYTHON=${PYTHON:-python}
OUT=${OUT:-docs/results/sim2real}
DEFAULT=${DEFAULT:-qfaap/shipped/assets/grconvnet/model.pt}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}

# fold|the development images it trains on ("-": none)|the ones it is scored on
FOLD_TABLE=("A|100 124|125 149" "B|125 149|100 124" "all|-|100 149")

# name|training set (make-dataset flags after --out)|train-model flags (REAL: the fold's folder of real images)|what
FINE_TUNE="--dataset ocid --channel-size 32 --init $DEFAULT --epochs 3 --batches-per-epoch 100 --lr 0.0003 --lr-milestones 2"
SCRATCH="--dataset cornell --channel-size 16 --epochs 6 --batches-per-epoch 100 --lr-milestones 4"
VARIANT_TABLE=(
  "default-rgbd-height|--kind clutter --n 800 --seed 1|$FINE_TUNE --modality rgbd --depth-kind height --rotation any --mix cornell:REAL:24 --mix-split all|the shipped default widened to RGB-D (its depth filters start at 0), fine-tuned on its clutter scenes plus the fold's 25 real images x 24, any-angle turns, 300 steps"
  "dr-rgbd-height|--kind single --n 800 --seed 1 --randomize cornell|$SCRATCH --modality rgbd --depth-kind height|domain randomisation, RGB-D with the height depth, no real image: dr-rgbd of levers.md with the shared depth alone changed (trained once, scored on all 50)"
  "dr-rgbd-height-real|--kind single --n 800 --seed 1 --randomize cornell|$SCRATCH --modality rgbd --depth-kind height --mix cornell:REAL:8 --mix-split all|domain randomisation, RGB-D with the height depth, plus the fold's 25 real images x 8: dr-rgbd-real of levers.md with the shared depth and the folds"
  "default-rgbd-height-mosaic|--kind clutter --n 800 --seed 1|$FINE_TUNE --modality rgbd --depth-kind height --rotation any --mix cornell:REAL:24 cornell:REAL:8:3x3 --mix-split all|default-rgbd-height plus the fold's real images x 8 as 3x3 mosaics (qfaap.training.mosaic: each object shrunk 3 times, to the wide real-hand view's block size), 300 steps"
  "default-rgbd-height-sim|--kind clutter --n 800 --seed 1|$FINE_TUNE --modality rgbd --depth-kind height --rotation any|the real-count curve at 0: default-rgbd-height with no real image (its clutter scenes alone), 300 steps"
  "default-rgbd-height-real6|--kind clutter --n 800 --seed 1|$FINE_TUNE --modality rgbd --depth-kind height --rotation any --mix cornell:REAL@6:100 --mix-split all|the real-count curve at 6: default-rgbd-height with the fold's first 6 real images x 100 (600 real items a pass, as at 25 x 24), 300 steps"
  "default-rgbd-height-real6-seed1|--kind clutter --n 800 --seed 1|$FINE_TUNE --modality rgbd --depth-kind height --rotation any --mix cornell:REAL@6:100 --mix-split all --seed 1|default-rgbd-height-real6 again with --seed 1 (other initial draws of batches and augmentations), 300 steps"
  "default-rgbd-height-real12|--kind clutter --n 800 --seed 1|$FINE_TUNE --modality rgbd --depth-kind height --rotation any --mix cornell:REAL@12:50 --mix-split all|the real-count curve at 12: default-rgbd-height with the fold's first 12 real images x 50 (600 real items a pass, as at 25 x 24), 300 steps"
  "default-rgb-any|--kind clutter --n 800 --seed 1|$FINE_TUNE --modality rgb --rotation any --mix cornell:REAL:24 --mix-split all|default-rgbd-height without depth: the shipped default fine-tuned on its clutter scenes plus the fold's 25 real images x 24, any-angle turns, 300 steps"
)

source "$(dirname "$0")/_cornell_links.sh"
$QFAAP make-dataset --kind clutter --n 40 --out "$DATA/test_novel_224" --seed 1000 --size 224 --objects novel \
  --workers "$WORKERS" --no-progress
$QFAAP make-dataset --kind clutter --n 160 --out "$DATA/val_train_objects_160" --seed 3000 --size 224 \
  --objects train --workers "$WORKERS" --no-progress

# score_sim RUN: RUN's last.pt on the novel-object and the validation scenes (once)
score_sim() {
  local run=$1 set
  for set in eval_sim:test_novel_224 eval_val:val_train_objects_160; do
    [[ -f "$run/${set%%:*}/results.csv" ]] || $QFAAP eval --checkpoint "$run/train/last.pt" --dataset ocid \
      --root "$DATA/${set#*:}" --split all --split-mode image --pqgd-iters 0 --no-noise --overlays 0 \
      --no-progress --out "$run/${set%%:*}"
  done
}

# train_fold NAME RENDER TRAIN WHAT FOLD REAL FIRST: one variant's model of one fold (FIRST: the id of its first
# training image), then its simulator scores
train_fold() {
  local name=$1 render=$2 train=$3 what=$4 fold=$5 real=$6 first=$7 set_name run resume set k subset
  while [[ "$train" =~ REAL@([0-9]+) ]]; do
    k=${BASH_REMATCH[1]}
    subset="$DATA/cornell_$(printf '%04d' "$first")-$(printf '%04d' $((first + k - 1)))"
    cornell_links "$CORNELL" "$subset" "$first" $((first + k - 1))
    train=${train//REAL@$k/$subset}
  done
  set_name=$(echo "$render" | tr -d '-' | tr ' ' '_' | tr -s '_')
  # shellcheck disable=SC2086 # the flag lists are word lists on purpose
  $QFAAP make-dataset $render --size 224 --out "$DATA/train_$set_name" --workers "$WORKERS" --no-progress
  run="$RUNS/$name.fold-$fold"
  resume=$([ -f "$run/train/last.pt" ] && echo --resume || true)
  # shellcheck disable=SC2086
  $QFAAP train-model $resume --config configs/train/grconvnet_sim.yaml --root "$DATA/train_$set_name" \
    --max-eval-samples 40 --no-progress ${train//REAL/$real} --out "$run/train"
  printf '%s\n' "$what" > "$run/what.txt"
  score_sim "$run"
}

for fold_row in "${FOLD_TABLE[@]}"; do
  IFS='|' read -r fold train_ids _ <<< "$fold_row"
  [[ " ${FOLDS:-A B all} " != *" $fold "* ]] && continue
  real=- first=-
  if [[ "$train_ids" != "-" ]]; then
    read -r first last <<< "$train_ids"
    real="$DATA/cornell_$(printf '%04d' "$first")-$(printf '%04d' "$last")"
    cornell_links "$CORNELL" "$real" "$first" "$last"
  fi
  for row in "${VARIANT_TABLE[@]}"; do
    IFS='|' read -r name render train what <<< "$row"
    [[ -n "${VARIANTS:-}" && " $VARIANTS " != *" $name "* ]] && continue
    # a variant with real images trains in folds A and B, one without them in fold "all" alone
    if [[ "$train" == *REAL* ]]; then [[ "$real" != - ]] || continue; else [[ "$real" == - ]] || continue; fi
    train_fold "$name" "$render" "$train" "$what" "$fold" "$real" "$first"
  done
done

# Weight-space blends of the shipped default (widened to RGB-D) with each fold's default-rgbd-height
# (scripts/blend_weights.py, WiSE-FT): no training, a fold's blend is scored where its fine-tune is.
for fold in A B; do
  tuned="$RUNS/default-rgbd-height.fold-$fold/train/last.pt"
  [[ -f "$tuned" && " ${FOLDS:-A B all} " == *" $fold "* ]] || continue
  for a in ${BLENDS-0.5 0.7}; do
    run="$RUNS/blend-rgbd-height-$a.fold-$fold"
    mkdir -p "$run/train"
    [[ -f "$run/train/last.pt" ]] || $PYTHON scripts/blend_weights.py --base "$DEFAULT" --tuned "$tuned" \
      --alpha "$a" --out "$run/train/last.pt"
    printf '%s\n' "default-rgbd-height's weights x $a + the shipped default's (widened, depth filters 0) x \
$(awk "BEGIN {print 1 - $a}"), no training" > "$run/what.txt"
    score_sim "$run"
  done
done

# each fold's models on the development images they did not train on (the shipped default beside them, for
# comparison: levers.py skips it)
mkdir -p "$OUT"
shopt -s nullglob
reals=()
for fold_row in "${FOLD_TABLE[@]}"; do
  IFS='|' read -r fold _ score_ids <<< "$fold_row"
  read -r first last <<< "$score_ids"
  models=("$RUNS"/*.fold-"$fold"/train/last.pt)
  [[ ${#models[@]} -gt 0 ]] || continue
  $PYTHON scripts/real_cornell.py --root "$CORNELL" --ids "pcd$(printf '%04d' "$first")" "pcd$(printf '%04d' "$last")" \
    --checkpoint "$DEFAULT" "${models[@]}" --out "$OUT/real_kfold_$fold${REAL_TAG:-}.md"
  reals+=("$OUT/real_kfold_$fold${REAL_TAG:-}.csv")
done
keep=()
[[ -f "$OUT/levers_kfold.csv" ]] && keep=(--keep "$OUT/levers_kfold.csv")
$PYTHON scripts/results/levers.py collect --folds --runs "$RUNS" --real "${reals[@]}" "${keep[@]}" \
  --out "$OUT/levers_kfold.csv"
$PYTHON scripts/results/levers.py report --kfold --csv "$OUT/levers_kfold.csv" --out "$OUT/levers_kfold.md"
