"""scripts/probe_adjacent.py on one rendered ND-ACC trial: one row per gate, counts within the trial's truth."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pybullet")
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def test_probe_adjacent_prints_a_row_per_gate():
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "probe_adjacent.py"), "--pairs", "1", "--trials",
                          "1", "--seed-depth", "0", "1000"], capture_output=True, text=True, timeout=300,
                         cwd=ROOT, env={"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "PATH": ""})
    assert res.returncode == 0, res.stderr[-2000:]
    rows = [line.split(" | ") for line in res.stdout.splitlines() if line.startswith("| ") and "gate" not in line]
    assert [r[0].strip("| ") for r in rows] == ["off", "0 mm", "1000 mm"]
    off, zero, huge = rows
    # a 1 m gate keeps every seed: the same region as no gate; a 0 mm gate can only lose coverage
    assert off[1:] == huge[1:]
    assert float(zero[1]) <= float(off[1])
    missed, touching = map(int, off[4].split("/"))
    assert touching >= 1 and 0 <= missed <= touching
    bad = subprocess.run([sys.executable, str(ROOT / "scripts" / "probe_adjacent.py"), "--seed-depth", "-1"],
                         capture_output=True, text=True, cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert bad.returncode == 2 and "--seed-depth values must be >= 0" in bad.stderr
