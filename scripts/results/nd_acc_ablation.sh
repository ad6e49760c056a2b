#!/usr/bin/env bash
# The ND-ACC ablation of docs/sim-trials.md: the shipped AQP (paper loss, squares) against AQPs trained in hand
# silhouettes (--placement hand) and with the neighbourhood term (lambda = 3, r = 24 px), each at margin 0 and
# 8 px, 10 pairs x 10 trials: the runs are kept under docs/results/$MODEL/runs/ and regenerate.sh makes
# docs/results/$MODEL/nd_acc_ablation.md. HAND_PATCH and RING_PATCH name ready patches; unset, they are trained
# here with the shipped AQP's budget (10 epochs x 30 batches) on $DATA/clutter, rendered here when missing
# (qfaap make-dataset --kind clutter --n 400 --seed 1 --size 224, about 10 min).
# Settings: see scripts/results/_common.sh (SMALL=1: a tiny check).
source "$(dirname "$0")/_common.sh"
# the patches are compared on the paper's rows and the noise control only
METHODS=${METHODS:-original original-sz qfaap noise-sz}
DATA=${DATA:-data/sim}
train_patch() {   # train_patch OUT [optimize-aqp FLAGS...]: prints the patch it trained
  local out=$1
  shift
  if [[ "${SMALL:-0}" == 1 ]]; then
    local budget=(--epochs 1 --batches-per-epoch 2 --val-limit 4)
  else
    local budget=(--epochs 10 --batches-per-epoch 30 --lr-milestones 7 9 --val-limit 40)
  fi
  if [[ ! -d "$DATA/clutter" ]]; then
    local n=400
    [[ "${SMALL:-0}" == 1 ]] && n=8
    $QFAAP make-dataset --kind clutter --n "$n" --out "$DATA/clutter" --seed 1 --size 224 --workers "$(( WORKERS > 0 ? WORKERS : 1 ))" >&2
  fi
  [[ -f "$out/state.pt" ]] && resume=(--resume) || resume=()
  $QFAAP optimize-aqp --config "$ROOT/configs/aqp/paper.yaml" --checkpoint "$CHECKPOINT" --dataset ocid \
    --root "$DATA/clutter" --batch-size 8 "${budget[@]}" --device cpu --threads 1 --out "$out" "${resume[@]}" "$@" >&2
  echo "$out/aqp_best.png"
}
HAND_PATCH=${HAND_PATCH:-$(train_patch "$RUNS/nd_acc_ablation/aqp_hand" --placement hand)}
RING_PATCH=${RING_PATCH:-$(train_patch "$RUNS/nd_acc_ablation/aqp_ring" --placement hand --ring-weight 3 --ring-px 24)}
order=0
for v in "shipped:$PATCH" "hand:$HAND_PATCH" "ring:$RING_PATCH"; do
  for m in 0 8; do
    run="$RUNS/nd_acc_ablation/${v%%:*}-margin$m"
    PATCH=${v#*:} sim_trials "$run" --protocol nd-acc --safety-margin-px "$m"
    keep "$run" nd_acc_ablation "ND-ACC ablation: the shipped AQP, hand silhouettes (--placement hand) and the neighbourhood term (lambda 3, r 24 px), margin 0 and 8 px" \
      "${v%%:*} AQP, margin $m px" $order
    order=$((order + 1))
  done
done
regenerate
