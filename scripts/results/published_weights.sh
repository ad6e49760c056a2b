#!/usr/bin/env bash
# The GR-ConvNet authors' published Cornell model, converted by `qfaap import-weights`, on real Cornell images:
# O-ACC under `--o-acc-protocol exact` and `reference`, beside what the authors' own evaluate.py gives on the same
# images (docs/results/real/authors_*.json: their code run outside qfaap, one outcome per image; how: docs/published-weights.md).
#   CORNELL [data/cornell]   a Cornell folder with pcd0100-pcd0149 (public repository yoon-dongmin/Cornell-Dataset)
#   SHARED  [../shared/data/real-samples]   cornell-10 and upstream-grconvnet/epoch_30_iou_0.97
#   RUNS    [runs/results]   where the converted checkpoint goes
# pcd0150-pcd0199 are a held-out test and are not scored here.
source "$(dirname "$0")/_real.sh"
convert_published
$PYTHON scripts/real_cornell.py --root "$SHARED/cornell-10" --checkpoint "$CKPT" \
  --authors $OUT/authors_cornell10.json --out $OUT/cornell10.md
$PYTHON scripts/real_cornell.py --root "$CORNELL" --ids pcd0100 pcd0149 --checkpoint "$CKPT" \
  --authors $OUT/authors_pcd0100-0149.json --out $OUT/cornell_pcd0100-0149.md
