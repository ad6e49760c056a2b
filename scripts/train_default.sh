#!/usr/bin/env bash
# The commands of the shipped default model (qfaap.shipped.DEFAULT_MODEL): runs scripts/train_<default>.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
name=$(python -c "from qfaap.shipped import DEFAULT_MODEL; print(DEFAULT_MODEL)")
exec bash "scripts/train_$name.sh" "$@"
