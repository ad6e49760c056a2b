"""scripts/results/*.sh at tiny size (SMALL=1): each runs its trials, then trials-report, and writes its Markdown."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pybullet")
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def _run(script: str, tmp_path: Path, **env) -> Path:
    full = dict(os.environ, SMALL="1", WORKERS="0", TRIALS="1", RUNS=str(tmp_path / "runs"), OMP_NUM_THREADS="1",
                QFAAP=f"{sys.executable} -m qfaap", PYTHON=sys.executable,
                PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]), **env)
    res = subprocess.run(["bash", str(ROOT / "scripts" / "results" / script)], env=full, cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return tmp_path / "runs"


def test_nd_acc_script_reports_both_margins(tmp_path):
    runs = _run("nd_acc.sh", tmp_path, METHODS="original original-sz qfaap")
    md = (runs / "docs" / "nd_acc.md").read_text()   # SMALL=1 never writes into docs/results
    assert md.startswith("# ND-ACC, ggcnn, safety margin 0 and 8 px")   # MODEL defaults to the shipped default
    assert "Made by `scripts/results/nd_acc.sh`" in md
    assert "| margin 0 px | nd-acc |" in md and "| margin 8 px | nd-acc |" in md
    assert "McNemar p (exact, two-sided)" in md and "| margin 8 px: Original-SZ | margin 8 px: QFAAP | 1 |" in md
    rep = json.loads((runs / "nd_acc" / "report" / "report.json").read_text())
    assert [r["settings"]["policy"]["safety_margin_px"] for r in rep["runs"]] == [0, 8]
    assert {(e["run"], e["method"], e["n"]) for e in rep["rates"]} == {
        (run, m, 1) for run in ("margin 0 px", "margin 8 px") for m in ("original", "original-sz", "qfaap")}


def test_ch_rate_script_shows_not_executed(tmp_path):
    runs = _run("ch_rate.sh", tmp_path, METHODS="original qfaap", OBJECTS="2")
    md = (runs / "docs" / "ch_rate.md").read_text()
    assert "| Scenarios | S1 | Overall (%) | 95 % CI (%) | not executed |" in md
    assert "not executed: unreachable" in md and "Lift (an object lifted" in md
    rep = json.loads((runs / "ch_rate" / "report" / "report.json").read_text())
    for e in rep["rates"]:   # one trial per method and run: executed or not, never both
        assert e["n"] + sum(e["not_executed"].values()) == 1


def test_ceiling_script_reports_every_condition(tmp_path):
    runs = _run("ceiling.sh", tmp_path)
    md = (runs / "docs" / "ceiling.md").read_text()
    for label in ("Original-SZ", "QFAAP", "Band", "Oracle-Suppress", "Oracle-Promote"):
        assert f"| ceiling probe | {label} | 0/1 |" in md or f"| ceiling probe | {label} | 1/1 |" in md
    assert "**Median best quality per condition**" in md and "| oracle-promote |" in md
