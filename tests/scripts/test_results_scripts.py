"""scripts/results/*.sh at tiny size (SMALL=1): each runs its trials, keeps them, and regenerate.py turns the kept
runs into the report with those trials in it; regenerating again changes no byte."""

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
    """Run a results script at tiny size; returns its docs folder (SMALL=1 never writes into docs/results)."""
    full = {**os.environ, "SMALL": "1", "WORKERS": "0", "TRIALS": "1", "RUNS": str(tmp_path / "runs"),
            "OMP_NUM_THREADS": "1", "QFAAP": f"{sys.executable} -m qfaap", "PYTHON": sys.executable,
            "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]), **env}
    res = subprocess.run(["bash", str(ROOT / "scripts" / "results" / script)], env=full, cwd=tmp_path,
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    return tmp_path / "runs" / "docs" / DEFAULT_MODEL


def _regenerates_the_same(docs: Path) -> None:
    before = {p: p.read_bytes() for p in docs.glob("*.md")}
    subprocess.run([sys.executable, str(ROOT / "scripts" / "results" / "regenerate.py"), "--docs", str(docs.parent),
                    "--no-quotes"], check=True, capture_output=True)
    assert {p: p.read_bytes() for p in docs.glob("*.md")} == before


def _kept(docs: Path, name: str) -> dict:
    run = docs / "runs" / name
    assert sorted(p.name for p in run.iterdir()) == ["made_by.txt", "report.json", "run.json", "trials.jsonl.gz"]
    assert "sim-trials" in (run / "made_by.txt").read_text() or "probe_ceiling" in (run / "made_by.txt").read_text()
    return json.loads((run / "report.json").read_text())


def test_nd_acc_script_keeps_both_margins_and_regenerates_its_table(tmp_path):
    docs = _run("nd_acc.sh", tmp_path, METHODS="original original-sz qfaap")
    for m in (0, 8):
        assert _kept(docs, f"nd_acc_margin{m}") == [{"report": "nd_acc", "name": f"margin {m} px", "order": m // 8,
                                                    "title": f"ND-ACC, {DEFAULT_MODEL}, safety margin 0 and 8 px",
                                                    "baseline": None, "script": "scripts/results/nd_acc.sh"}]
    md = (docs / "nd_acc.md").read_text()
    assert md.startswith(f"# ND-ACC, {DEFAULT_MODEL}, safety margin 0 and 8 px")
    # each column names its script and the command it ran
    assert "margin 0 px: made by `bash scripts/results/nd_acc.sh`, which ran `" in md and "--safety-margin-px 8" in md
    assert "| margin 0 px | nd-acc |" in md and "| margin 8 px | nd-acc |" in md
    assert "| margin 8 px: Original-SZ | margin 8 px: QFAAP | 1 |" in md      # the one trial, paired
    _regenerates_the_same(docs)


def test_ch_rate_script_shows_not_executed(tmp_path):
    docs = _run("ch_rate.sh", tmp_path, METHODS="original qfaap", OBJECTS="2")
    md = (docs / "ch_rate.md").read_text()
    assert "| Scenarios | S1 | Overall (%) | 95 % CI (%) | not executed |" in md
    assert "not executed: unreachable" in md and "Lift (an object lifted" in md
    assert "Safety by the simulator's 3D truth (CH-Rate)" in md
    _regenerates_the_same(docs)


def test_ceiling_script_keeps_the_probe_log(tmp_path):
    # WORKERS=2: two probe processes share the folder (--shard), then the report covers both trials
    docs = _run("ceiling.sh", tmp_path, WORKERS="2", TRIALS="2")
    assert _kept(docs, "ceiling_margin8")[0]["report"] == "ceiling"
    md = (docs / "ceiling.md").read_text()
    for label in ("Original-SZ", "QFAAP", "Band", "Oracle-Suppress", "Oracle-Promote"):
        assert any(f"| ceiling probe | {label} | {k}/2 |" in md for k in range(3))
    _regenerates_the_same(docs)


def test_safeguards_script_shares_the_margin_8_run_and_tests_against_original_sz(tmp_path):
    docs = _run("safeguards.sh", tmp_path, METHODS="original-sz adjacent-sz", MIN_HEIGHT="5", PROTOCOLS="nd-acc")
    # the run without clearance is nd_acc.sh's margin-8 run, kept once, a column of the safeguards report
    assert [s["report"] for s in _kept(docs, "nd_acc_margin8")] == ["safeguards_nd_acc"]
    md = (docs / "safeguards_nd_acc.md").read_text()
    assert md.startswith(f"# Safeguards, nd-acc, {DEFAULT_MODEL}, safety margin 8 px")
    assert "--clearance-mm 10" in md and "--min-object-height-mm 5" in md
    assert "| clearance 0 mm: Original-SZ | clearance 10 mm: Adjacent-SZ |" in md   # baseline first
    _regenerates_the_same(docs)
