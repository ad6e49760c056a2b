# Sourced by the real-image scripts (published_weights.sh, aqp_real.sh): their shared settings and the GR-ConvNet
# authors' Cornell model converted to a qfaap checkpoint.
set -euo pipefail
CORNELL=${CORNELL:-data/cornell}
SHARED=${SHARED:-../shared/data/real-samples}
RUNS=${RUNS:-runs/results}
QFAAP=${QFAAP:-qfaap}
PYTHON=${PYTHON:-python}
OUT=docs/results/real
CKPT=$RUNS/grconvnet_cornell_ch16.pt

# convert_published: `qfaap import-weights` of the published file into $CKPT
convert_published() {
  $QFAAP import-weights "$SHARED/upstream-grconvnet/epoch_30_iou_0.97" --out "$CKPT"
}
