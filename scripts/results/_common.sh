# Sourced by scripts/results/*.sh: the shared settings, the SMALL mode, keeping runs and regenerating the reports.
#
# Environment (defaults in brackets):
#   MODEL [the shipped default]  a shipped model's name (qfaap/shipped/assets/<MODEL>/)
#   CHECKPOINT, PATCH [that model's model.pt and aqp.png]
#   RUNS [runs/results/$MODEL]  where the trial runs go (re-running continues the runs there:
#                         delete the folder for fresh ones)
#   DOCS [docs/results/$MODEL]  where each script writes its Markdown table (SMALL=1: $RUNS/docs)
#   PAIRS, SCENES, TRIALS [10, 10, 10]  OBJECTS [10] objects per clutter scene
#   PQGD [5] PQGD iterations  STEPS [40] Adam steps of the ceiling probe  SEED [0]  WORKERS [1]
#   METHODS [original original-sz qfaap noise-sz adjacent-sz qfaap-adjacent-sz recommended qfaap-recommended]
#                         the policies compared on each trial (adding one to a finished run needs a fresh run folder)
#   KEEP [docs/results/$MODEL/runs; SMALL=1: $RUNS/docs/$MODEL/runs]  where finished runs are kept as evidence
#                         (compressed logs): scripts/results/regenerate.sh turns them into the published files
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
RUNS=${RUNS:-runs/results/$MODEL}
SEED=${SEED:-0}
WORKERS=${WORKERS:-1}
if [[ "${SMALL:-0}" == 1 ]]; then
  PAIRS=${PAIRS:-1} SCENES=${SCENES:-1} TRIALS=${TRIALS:-2} OBJECTS=${OBJECTS:-3} PQGD=${PQGD:-1} STEPS=${STEPS:-2}
  DOCS=${DOCS:-$RUNS/docs}   # never overwrite the published tables with a tiny run
  KEEP=${KEEP:-$DOCS/$MODEL/runs}
else
  PAIRS=${PAIRS:-10} SCENES=${SCENES:-10} TRIALS=${TRIALS:-10} OBJECTS=${OBJECTS:-10} PQGD=${PQGD:-5} STEPS=${STEPS:-40}
  DOCS=${DOCS:-$ROOT/docs/results}
  KEEP=${KEEP:-$DOCS/$MODEL/runs}
fi
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
# The paper's rows and controls, then the geometric safeguard alone and combined with QFAAP (one trial
# scores every method on the same scene, so the extra rows cost only their decision time).
DEFAULT_METHODS="original original-sz qfaap noise-sz adjacent-sz qfaap-adjacent-sz recommended qfaap-recommended"

# sim_trials OUT [FLAGS...]: one sim-trials run with the shared settings (continued if OUT holds one); the
# command, with paths relative to the repository, goes to OUT/made_by.cmd for keep()
sim_trials() {
  local out=$1
  shift
  # shellcheck disable=SC2086 # QFAAP and METHODS are word lists on purpose
  local cmd=($QFAAP sim-trials --checkpoint "$CHECKPOINT" --patch "$PATCH" --methods ${METHODS:-$DEFAULT_METHODS}
    --pairs "$PAIRS" --scenes "$SCENES" --objects-per-scene "$OBJECTS" --trials "$TRIALS" --pqgd-iters "$PQGD"
    --seed "$SEED" --workers "$WORKERS" --out "$out" --resume "$@")
  "${cmd[@]}"
  printf '%q ' "${cmd[@]}" | sed "s#$ROOT/##g; s# \$##" > "$out/made_by.cmd"
}

# keep RUN REPORT TITLE NAME ORDER [BASELINE]: the finished RUN kept under $KEEP as a column NAME (place ORDER)
# of $DOCS/$MODEL/REPORT.md, with the command that made it (RUN/made_by.cmd) and the script that ran it;
# regenerate.sh makes the file
keep() {
  local run=$1 report=$2 title=$3 name=$4 order=$5 baseline=${6:-}
  local dest
  # named after the run (nd_acc/margin8 -> nd_acc_margin8): a run that is a column of several reports is kept once
  dest="$KEEP/$(realpath --relative-to="$RUNS" "$run" | tr '/' '_')"
  $PYTHON "$ROOT/scripts/results/keep.py" "$run" "$dest" --report "$report" --title "$title" --name "$name" \
    --order "$order" --made-by "$(cat "$run/made_by.cmd")" --script "scripts/results/$(basename "$0")" \
    ${baseline:+--baseline "$baseline"}
}

# regenerate: every published file from the kept runs (SMALL=1: only those under $DOCS)
regenerate() {
  $PYTHON "$ROOT/scripts/results/regenerate.py" --docs "$DOCS" $([[ "${SMALL:-0}" == 1 ]] && echo --no-quotes)
}
