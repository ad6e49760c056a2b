"""scripts/results/*.sh at tiny size (SMALL=1): each runs its trials, then trials-report, and writes its Markdown."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from qfaap.shipped.registry import DEFAULT_MODEL

pytest.importorskip("pybullet")
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def _run(script: str, tmp_path: Path, **env) -> Path:
    full = {**os.environ, "SMALL": "1", "WORKERS": "0", "TRIALS": "1", "RUNS": str(tmp_path / "runs"),
            "OMP_NUM_THREADS": "1", "QFAAP": f"{sys.executable} -m qfaap", "PYTHON": sys.executable,
            "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]), **env}
    res = subprocess.run(["bash", str(ROOT / "scripts" / "results" / script)], env=full, cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return tmp_path / "runs"


def test_nd_acc_script_reports_both_margins(tmp_path):
    runs = _run("nd_acc.sh", tmp_path, METHODS="original original-sz qfaap")
    md = (runs / "docs" / "nd_acc.md").read_text()   # SMALL=1 never writes into docs/results
    assert md.startswith(f"# ND-ACC, {DEFAULT_MODEL}, safety margin 0 and 8 px")   # MODEL defaults to the shipped one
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
    # WORKERS=2: two probe processes share the folder (--shard), then the table covers both trials
    runs = _run("ceiling.sh", tmp_path, WORKERS="2", TRIALS="2")
    md = (runs / "docs" / "ceiling.md").read_text()
    for label in ("Original-SZ", "QFAAP", "Band", "Oracle-Suppress", "Oracle-Promote"):
        assert any(f"| ceiling probe | {label} | {k}/2 |" in md for k in range(3))
    shards = [(runs / "ceiling" / "probe" / f"shard{i}.log").read_text() for i in (0, 1)]
    assert "nd-acc/0/0 " in shards[0] and "nd-acc/0/1 " in shards[1]
    assert "**Median best quality per condition**" in md and "| oracle-promote |" in md


def test_safeguards_script_tests_every_column_against_original_sz(tmp_path):
    runs = _run("safeguards.sh", tmp_path, METHODS="original-sz adjacent-sz", MIN_HEIGHT="5")
    for proto, title in (("nd_acc", "nd-acc"), ("ch_rate", "ch-rate")):
        md = (runs / "docs" / f"safeguards_{proto}.md").read_text()
        assert md.startswith(f"# Safeguards, {title}, {DEFAULT_MODEL}, safety margin 8 px")
        rep = json.loads((runs / f"safeguards_{proto}" / "report" / "report.json").read_text())
        policies = [r["settings"]["policy"] for r in rep["runs"]]   # run.json records non-default settings
        assert [(p.get("clearance_mm", 0), p.get("min_object_height_mm", 0)) for p in policies] == [
            (0, 0), (10, 0), (10, 5)]
        assert all(p["safety_margin_px"] == 8 for p in policies)
        # the run without clearance is the margin-8 run that nd_acc.sh / ch_rate.sh share
        assert (runs / proto / "margin8" / "trials.jsonl").is_file()
        assert "| clearance 0 mm: Adjacent-SZ | clearance 10 mm: Original-SZ |" not in md   # baseline first
        assert "| clearance 0 mm: Original-SZ | clearance 10 mm: Adjacent-SZ |" in md
