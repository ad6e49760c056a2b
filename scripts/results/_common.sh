# Sourced by scripts/results/*.sh: the shared settings, the SMALL mode and the report step.
#
# Environment (defaults in brackets):
#   MODEL [the shipped default]  a shipped model's name (qfaap/shipped/assets/<MODEL>/)
#   CHECKPOINT, PATCH [that model's model.pt and aqp.png]
#   RUNS [runs/results]   where the trial runs and reports go (re-running continues the runs there:
#                         delete the folder for fresh ones)
#   DOCS [docs/results/$MODEL]  where each script writes its Markdown table (SMALL=1: $RUNS/docs)
#   PAIRS, SCENES, TRIALS [10, 10, 10]  OBJECTS [10] objects per clutter scene
#   PQGD [5] PQGD iterations  STEPS [40] Adam steps of the ceiling probe  SEED [0]  WORKERS [1]
#   METHODS [original original-sz qfaap noise-sz adjacent-sz qfaap-adjacent-sz]  the policies compared
#                         on each trial (adding one to a finished run needs a fresh run folder)
#   SMALL=1               a tiny run (1 pair / scene, 2 trials, 3 objects, PQGD 1, 2 steps) that only
#                         shows the script works; its numbers mean nothing
#   QFAAP [qfaap], PYTHON [python]  the commands to call (e.g. QFAAP="python -m qfaap")
set -euo pipefail
ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
QFAAP=${QFAAP:-qfaap}
PYTHON=${PYTHON:-python}
MODEL=${MODEL:-$($PYTHON -c 'from qfaap.shipped import DEFAULT_MODEL; print(DEFAULT_MODEL)')}
CHECKPOINT=${CHECKPOINT:-$ROOT/qfaap/shipped/assets/$MODEL/model.pt}
PATCH=${PATCH:-$ROOT/qfaap/shipped/assets/$MODEL/aqp.png}
RUNS=${RUNS:-runs/results}
SEED=${SEED:-0}
WORKERS=${WORKERS:-1}
if [[ "${SMALL:-0}" == 1 ]]; then
  PAIRS=${PAIRS:-1} SCENES=${SCENES:-1} TRIALS=${TRIALS:-2} OBJECTS=${OBJECTS:-3} PQGD=${PQGD:-1} STEPS=${STEPS:-2}
  DOCS=${DOCS:-$RUNS/docs}   # never overwrite the published tables with a tiny run
else
  PAIRS=${PAIRS:-10} SCENES=${SCENES:-10} TRIALS=${TRIALS:-10} OBJECTS=${OBJECTS:-10} PQGD=${PQGD:-5} STEPS=${STEPS:-40}
  DOCS=${DOCS:-$ROOT/docs/results/$MODEL}
fi
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
# The paper's rows and controls, then the geometric safeguard alone and combined with QFAAP (one trial
# scores every method on the same scene, so the extra rows cost only their decision time).
DEFAULT_METHODS="original original-sz qfaap noise-sz adjacent-sz qfaap-adjacent-sz"
SCRIPT="scripts/results/$(basename "$0")"
# What every table says about where it came from.
NOTE="Made by \`$SCRIPT\` (seed $SEED, PQGD N = $PQGD, checkpoint \`$(basename "$CHECKPOINT")\`, patch \`$(basename "$PATCH")\`); re-run it to reproduce. Rates with Wilson 95 % intervals; paired comparisons with the exact McNemar test."

# sim_trials OUT [FLAGS...]: one sim-trials run with the shared settings (continued if OUT holds one)
sim_trials() {
  local out=$1
  shift
  # shellcheck disable=SC2086 # QFAAP and METHODS are word lists on purpose
  $QFAAP sim-trials --checkpoint "$CHECKPOINT" --patch "$PATCH" --methods ${METHODS:-$DEFAULT_METHODS} \
    --pairs "$PAIRS" --scenes "$SCENES" --objects-per-scene "$OBJECTS" --trials "$TRIALS" --pqgd-iters "$PQGD" \
    --seed "$SEED" --workers "$WORKERS" --out "$out" --resume "$@"
}

# publish NAME TITLE [trials-report ARGS...]: the report into $RUNS/NAME/report, its Markdown to $DOCS/NAME.md
publish() {
  local name=$1 title=$2
  shift 2
  # shellcheck disable=SC2086
  $QFAAP trials-report "$@" --out "$RUNS/$name/report" --title "$title" --note "$NOTE"
  mkdir -p "$DOCS"
  cp "$RUNS/$name/report/report.md" "$DOCS/$name.md"
  echo "wrote $DOCS/$name.md"
}
