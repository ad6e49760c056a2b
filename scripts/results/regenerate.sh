#!/usr/bin/env bash
# Every file under docs/results/ and every quoted results table in README.md and docs/*.md, rebuilt from the
# evidence committed beside them (kept trial logs, per-image CSVs, eval tables): no simulation, no model, no data.
#   bash scripts/results/regenerate.sh && git diff --exit-code docs README.md      # what CI checks
set -euo pipefail
cd "$(dirname "$0")/../.."
exec "${PYTHON:-python}" scripts/results/regenerate.py "$@"
