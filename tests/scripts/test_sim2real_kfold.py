"""scripts/results/sim2real_kfold.sh's fold logic, with the qfaap CLI and Python replaced by a recorder: which
variant trains in which fold, on which real images."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# records each call's arguments, one line per call, and makes its --out folder as the real commands would
RECORDER = """#!/usr/bin/env bash
printf '%s\\n' "$*" >> "$CALLS"
while [[ $# -gt 0 ]]; do [[ $1 == --out ]] && mkdir -p "$2"; shift; done
"""


def _run(tmp_path: Path, variants: str, folds: str = "A B all") -> list[str]:
    cornell = tmp_path / "cornell"
    cornell.mkdir()
    for i in range(100, 150):
        for suffix in ("r.png", "d.tiff", "cpos.txt"):
            (cornell / f"pcd{i:04d}{suffix}").touch()
    recorder = tmp_path / "record"
    recorder.write_text(RECORDER)
    recorder.chmod(0o755)
    calls = tmp_path / "calls.txt"
    env = {**os.environ, "CALLS": str(calls), "QFAAP": str(recorder), "PYTHON": str(recorder),
           "CORNELL": str(cornell), "DATA": str(tmp_path / "sim"), "RUNS": str(tmp_path / "runs"),
           "OUT": str(tmp_path / "docs"), "VARIANTS": variants, "FOLDS": folds, "BLENDS": ""}
    res = subprocess.run(["bash", str(ROOT / "scripts" / "results" / "sim2real_kfold.sh")], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    return [c for c in calls.read_text().splitlines() if c.startswith("train-model")]


def test_a_real_count_variant_trains_each_fold_on_its_first_k_images(tmp_path):
    trains = _run(tmp_path, "default-rgbd-height-real6")
    assert len(trains) == 2                                       # folds A and B, not "all"
    sim = tmp_path / "sim"
    assert f"--mix cornell:{sim}/cornell_0100-0105:100 " in trains[0]
    assert f"--mix cornell:{sim}/cornell_0125-0130:100 " in trains[1]
    assert f"--out {tmp_path}/runs/default-rgbd-height-real6.fold-A/train" in trains[0]
    linked = sorted({p.name[:7] for p in (sim / "cornell_0125-0130").iterdir()})
    assert linked == [f"pcd{i:04d}" for i in range(125, 131)]
    assert (sim / "cornell_0125-0130" / "pcd0125r.png").resolve() == tmp_path / "cornell" / "pcd0125r.png"


def test_a_variant_without_real_images_trains_once_in_fold_all(tmp_path):
    trains = _run(tmp_path, "default-rgbd-height-sim default-rgbd-height")
    runs = [t.split("--out ")[1].split()[0] for t in trains]
    assert runs == [f"{tmp_path}/runs/default-rgbd-height.fold-A/train",
                    f"{tmp_path}/runs/default-rgbd-height.fold-B/train",
                    f"{tmp_path}/runs/default-rgbd-height-sim.fold-all/train"]
    assert "--mix" not in trains[2]
    assert f"--mix cornell:{tmp_path}/sim/cornell_0125-0149:24 " in trains[1]
