"""scripts/results/levers.py: the sim-to-real table joins each variant's run folder with real_cornell.py's
per-image CSV, and the Markdown is rebuilt from the CSV alone."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
LEVERS = ROOT / "scripts" / "results" / "levers.py"


def _variant(runs: Path, name: str, modality: str, seconds: list[float], sim_o_acc: float) -> None:
    train = runs / name / "train"
    train.mkdir(parents=True)
    (runs / name / "what.txt").write_text(f"{name} described\n")
    (train / "config.yaml").write_text(yaml.safe_dump({"modality": modality, "epochs": len(seconds),
                                                       "batches_per_epoch": 50, "mix": []}))
    with open(train / "metrics.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, ["epoch", "seconds"])
        w.writeheader()
        w.writerows({"epoch": i + 1, "seconds": s} for i, s in enumerate(seconds))
    (runs / name / "eval_sim").mkdir()
    with open(runs / name / "eval_sim" / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, ["method", "images", "o_acc"])
        w.writeheader()
        w.writerow({"method": "original", "images": 40, "o_acc": sim_o_acc})


def _real_csv(path: Path, outcomes: dict[str, list[tuple[bool, bool]]]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, ["checkpoint", "images", "id", "exact", "reference"])
        w.writeheader()
        for label, hits in outcomes.items():
            for i, (exact, reference) in enumerate(hits):
                w.writerow({"checkpoint": label, "images": "x", "id": f"pcd{130 + i:04d}", "exact": exact,
                            "reference": reference})


def _levers(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(LEVERS), *args], capture_output=True, text=True, cwd=ROOT)


def test_each_variant_row_counts_its_own_checkpoint_and_its_cost(tmp_path):
    runs = tmp_path / "runs"
    _variant(runs, "plain-rgbd", "rgbd", [60.0, 120.0], 0.775)
    _variant(runs, "dr-rgb", "rgb", [30.0, 30.0, 30.0], 0.5)
    real = tmp_path / "real.csv"
    _real_csv(real, {f"{runs}/plain-rgbd/train/last.pt": [(True, True), (True, False), (False, False)],
                     f"{runs}/dr-rgb/train/last.pt": [(False, False), (True, True), (True, True)],
                     "model.pt": [(True, True)] * 3})        # a baseline row is not a variant
    out = tmp_path / "levers.csv"
    assert _levers("collect", "--runs", str(runs), "--real", str(real), "--out", str(out)).returncode == 0
    rows = {r["variant"]: r for r in csv.DictReader(open(out, newline=""))}
    assert sorted(rows) == ["dr-rgb", "plain-rgbd"]
    assert (rows["plain-rgbd"]["real_exact"], rows["plain-rgbd"]["real_reference"]) == ("2", "1")
    assert (rows["dr-rgb"]["real_exact"], rows["dr-rgb"]["modality"], rows["dr-rgb"]["steps"]) == ("2", "rgb", "150")
    assert rows["plain-rgbd"]["train_minutes"] == "3.0" and rows["dr-rgb"]["train_minutes"] == "1.5"

    md = tmp_path / "levers.md"
    assert _levers("report", "--csv", str(out), "--out", str(md)).returncode == 0
    text = md.read_text()
    assert "| plain-rgbd | plain-rgbd described | rgbd | 100 | 67 % [21-94] (2/3) | 33 % [6-79] (1/3) | " \
           "78 % [62-88] (31/40) | 3.0 |" in text
    first = text
    assert _levers("report", "--csv", str(out), "--out", str(md)).returncode == 0
    assert md.read_text() == first


def test_a_variant_the_real_csv_does_not_score_is_an_error(tmp_path):
    runs = tmp_path / "runs"
    _variant(runs, "dr-rgbd", "rgbd", [10.0], 0.7)
    real = tmp_path / "real.csv"
    _real_csv(real, {"model.pt": [(True, True)]})
    res = _levers("collect", "--runs", str(runs), "--real", str(real), "--out", str(tmp_path / "x.csv"))
    assert res.returncode != 0 and "dr-rgbd" in res.stderr and "real.csv" in res.stderr

