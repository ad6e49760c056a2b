#!/usr/bin/env bash
# The real-hands protocol (issue 36): the policy on the development views of hankpan99/DexYCB-Reproduction (a
# person's hand moving a blue and a green block; the hand's keypoints labelled), judged by those keypoints and the
# blocks, and the segmenter on HandSegmentationCV 01-10: docs/results/real/real_hands.{csv,md} (regenerate.sh
# rebuilds the .md from the committed .csv and .made_by.txt). The run folder keeps the per-frame rows and a picture.
#   DEXYCB [../data/dexycb-dev-full]  views 141722075121 and 140122073562, frames 0-72 every 6th, as
#       python scripts/results/real_data.py dexycb <mirror of hankpan99/DexYCB-Reproduction> DEXYCB
#     writes them (the six other views are a held-out test: refused)
#   HANDSEG [../data/handseg-dev]     HandSegmentationCV 01-10 (real_data.py handseg <mirror> HANDSEG; 11-30 refused)
#   SEGMENTERS [person skin: run-frames' default, then skin colour]  METHODS [original original-sz qfaap recommended]
#   CROP [resize]  MODELS [grconvnet grconvnet-real]: the shipped models, each with its AQP (run folders
#       real_hands_MODEL_SEGMENTER), or checkpoint files (RUN/train/last.pt: run folder real_hands_RUN_SEGMENTER;
#       no AQP, so METHODS without qfaap, e.g. METHODS="original recommended")
#   RUNS [runs/results]  OUT [docs/results/real]  TABLE [real_hands]: the table is OUT/TABLE.{csv,md}
#   MACHINE [N CPU cores]: what ran it, said beside the seconds per frame
#   PYTHON [python]
# Neither dataset has a licence file: they stay outside the repository; only the summary is committed.
set -euo pipefail
cd "$(dirname "$0")/../.."
DEXYCB=${DEXYCB:-../data/dexycb-dev-full}
HANDSEG=${HANDSEG:-../data/handseg-dev}
RUNS=${RUNS:-runs/results}
PYTHON=${PYTHON:-python}
OUT=${OUT:-docs/results/real}
mkdir -p "$OUT"
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}
# every segmenter's run (the default first, then skin colour, the earlier default, for comparison) into one table
summaries=() made_by=()
for model in ${MODELS:-grconvnet grconvnet-real}; do
  if [[ -f "$model" ]]; then checkpoint=$model name=$(basename "$(dirname "$(dirname "$model")")")
  else checkpoint=qfaap/shipped/assets/$model/model.pt name=$model; fi
  for seg in ${SEGMENTERS:-person skin}; do
    run=$RUNS/real_hands_${name}_$seg
    # shellcheck disable=SC2086 # METHODS is a word list on purpose
    $PYTHON scripts/results/real_hands.py --data "$DEXYCB" --handseg "$HANDSEG" --out "$run" --segmenter "$seg" \
      --checkpoint "$checkpoint" ${METHODS:+--methods $METHODS} --crop "${CROP:-resize}" \
      ${MACHINE:+--machine "$MACHINE"}
    summaries+=("$run/summary.csv") made_by+=("$run/summary.made_by.txt")
  done
done
TABLE=${TABLE:-real_hands}
{ head -n 1 "${summaries[0]}"; for f in "${summaries[@]}"; do tail -n +2 "$f"; done; } > "$OUT/$TABLE.csv"
cat "${made_by[@]}" > "$OUT/$TABLE.made_by.txt"
$PYTHON scripts/results/real_hands.py --from-csv "$OUT/$TABLE.csv" --out "$OUT/$TABLE.md"
