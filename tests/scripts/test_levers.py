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


def _variant(runs: Path, name: str, modality: str, seconds: list[float], sim_o_acc: float,
             channels: int = 16) -> None:
    train = runs / name / "train"
    train.mkdir(parents=True)
    (runs / name / "what.txt").write_text(f"{name} described\n")
    (train / "config.yaml").write_text(yaml.safe_dump({"modality": modality, "channel_size": channels, "epochs": len(seconds),
                                                       "batches_per_epoch": 50, "mix": []}))
    with open(train / "metrics.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, ["epoch", "seconds"])
        w.writeheader()
        w.writerows({"epoch": i + 1, "seconds": s} for i, s in enumerate(seconds))
    _scored(runs / name, sim_o_acc)


def _scored(folder: Path, sim_o_acc: float, val_o_acc: float = 0.625) -> None:
    for run, images, o_acc in (("eval_sim", 40, sim_o_acc), ("eval_val", 160, val_o_acc)):
        (folder / run).mkdir()
        with open(folder / run / "results.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, ["method", "images", "o_acc"])
            w.writeheader()
            w.writerow({"method": "original", "images": images, "o_acc": o_acc})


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
    _variant(runs, "dr-rgb", "rgb", [30.0, 30.0, 30.0], 0.5, channels=32)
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
    assert (rows["plain-rgbd"]["channels"], rows["dr-rgb"]["channels"]) == ("16", "32")
    assert rows["plain-rgbd"]["train_minutes"] == "3.0" and rows["dr-rgb"]["train_minutes"] == "1.5"

    md = tmp_path / "levers.md"
    assert _levers("report", "--csv", str(out), "--out", str(md)).returncode == 0
    text = md.read_text()
    assert "| plain-rgbd | plain-rgbd described | rgbd | 16 | 100 | 67 % [21-94] (2/3) | 33 % [6-79] (1/3) | " \
           "78 % [62-88] (31/40) | 62 % [55-70] (100/160) | 3.0 |" in text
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



def test_a_blend_reports_its_fine_tuned_runs_settings_and_its_own_scores(tmp_path):
    from qfaap.models import create_model, save_checkpoint

    runs = tmp_path / "runs"
    _variant(runs, "tuned", "rgb", [60.0], 0.5, channels=32)
    (runs / "blend-0.5" / "train").mkdir(parents=True)
    (runs / "blend-0.5" / "what.txt").write_text("half and half\n")
    save_checkpoint(runs / "blend-0.5" / "train" / "last.pt", create_model("ggcnn", in_channels=3, input_size=48),
                    blend={"base": "a.pt", "tuned": "/elsewhere/tuned/train/last.pt", "alpha": 0.5})
    _scored(runs / "blend-0.5", 0.75, val_o_acc=0.5)
    real = tmp_path / "real.csv"
    _real_csv(real, {f"{runs}/tuned/train/last.pt": [(True, True)], f"{runs}/blend-0.5/train/last.pt": [(False, True)]})
    out = tmp_path / "levers.csv"
    assert _levers("collect", "--runs", str(runs), "--real", str(real), "--out", str(out)).returncode == 0
    row = {r["variant"]: r for r in csv.DictReader(open(out, newline=""))}["blend-0.5"]
    assert (row["channels"], row["steps"], row["train_minutes"]) == ("32", "50", "1.0")      # the tuned run's
    assert (row["real_exact"], row["real_reference"], row["sim_o_acc"], row["val_o_acc"]) == ("0", "1", "0.75", "0.5")

    # a folder whose last.pt is no blend and that has no config is an error, not a silent row
    (runs / "stray" / "train").mkdir(parents=True)
    (runs / "stray" / "what.txt").write_text("?\n")
    save_checkpoint(runs / "stray" / "train" / "last.pt", create_model("ggcnn", in_channels=3, input_size=48))
    _real_csv(real, {f"{runs}/tuned/train/last.pt": [(True, True)], f"{runs}/blend-0.5/train/last.pt": [(False, True)],
                     f"{runs}/stray/train/last.pt": [(True, True)]})
    res = _levers("collect", "--runs", str(runs), "--real", str(real), "--out", str(out))
    assert res.returncode != 0 and "not a blend" in res.stderr


def test_a_variant_without_its_validation_eval_is_an_error_naming_the_file(tmp_path):
    runs = tmp_path / "runs"
    _variant(runs, "dr-rgb", "rgb", [10.0], 0.7)
    (runs / "dr-rgb" / "eval_val" / "results.csv").unlink()
    real = tmp_path / "real.csv"
    _real_csv(real, {f"{runs}/dr-rgb/train/last.pt": [(True, True)]})
    res = _levers("collect", "--runs", str(runs), "--real", str(real), "--out", str(tmp_path / "x.csv"))
    assert res.returncode == 2 and "eval_val" in res.stderr and "Traceback" not in res.stderr


def test_folds_become_one_row_that_counts_every_development_image_once(tmp_path):
    runs = tmp_path / "runs"
    _variant(runs, "wide.fold-A", "rgbd", [60.0, 60.0], 0.75)
    _variant(runs, "wide.fold-B", "rgbd", [90.0, 30.0], 0.5)
    for fold in ("A", "B"):
        cfg = yaml.safe_load((runs / f"wide.fold-{fold}" / "train" / "config.yaml").read_text())
        (runs / f"wide.fold-{fold}" / "train" / "config.yaml").write_text(
            yaml.safe_dump({**cfg, "depth_kind": "height", "mix": [f"cornell:fold{fold}:24"]}))
    real_a, real_b = tmp_path / "a.csv", tmp_path / "b.csv"
    _real_csv(real_a, {f"{runs}/wide.fold-A/train/last.pt": [(True, True), (True, False), (False, False)]})
    _real_csv(real_b, {f"{runs}/wide.fold-B/train/last.pt": [(True, False), (False, False)]})
    out = tmp_path / "kfold.csv"
    res = _levers("collect", "--folds", "--runs", str(runs), "--real", str(real_a), str(real_b), "--out", str(out))
    assert res.returncode == 0, res.stderr
    (row,) = list(csv.DictReader(open(out, newline="")))
    assert (row["variant"], row["folds"], row["depth"]) == ("wide", "A+B", "height")
    assert (row["real_images"], row["real_exact"], row["real_reference"]) == ("5", "3", "1")
    assert (row["sim_images"], row["sim_o_acc"], row["train_minutes"]) == ("80", "0.625", "4.0")
    md = tmp_path / "kfold.md"
    assert _levers("report", "--kfold", "--csv", str(out), "--out", str(md)).returncode == 0
    assert "| wide | wide.fold-A described | rgbd | height | 16 | 100 | 60 % [23-88] (3/5) | 20 % [4-62] (1/5) | " \
           "62 % [52-72] (50/80) | 62 % [57-68] (200/320) | 4.0 |" in md.read_text()
    # a run trained under bf16 autocast says so beside its cost (a config without the key is fp32)
    assert row["precision"] == "fp32"
    with open(out, "w", newline="") as fh:
        w = csv.DictWriter(fh, list(row))
        w.writeheader()
        w.writerow({**row, "precision": "bf16"})
    assert _levers("report", "--kfold", "--csv", str(out), "--out", str(md)).returncode == 0
    assert "| 62 % [57-68] (200/320) | 4.0 (bf16) |" in md.read_text()

    # one fold alone is not a cross-validated row
    (runs / "wide.fold-B" / "what.txt").unlink()
    res = _levers("collect", "--folds", "--runs", str(runs), "--real", str(real_a), "--out", str(out))
    assert res.returncode != 0 and "wide has only fold A" in res.stderr


def test_a_variant_without_real_images_is_one_fold_scored_on_all(tmp_path):
    runs = tmp_path / "runs"
    _variant(runs, "sim-only.fold-all", "rgbd", [60.0], 0.5)
    real = tmp_path / "all.csv"
    _real_csv(real, {f"{runs}/sim-only.fold-all/train/last.pt": [(False, False)] * 4 + [(True, True)]})
    out = tmp_path / "kfold.csv"
    assert _levers("collect", "--folds", "--runs", str(runs), "--real", str(real), "--out", str(out)).returncode == 0
    (row,) = list(csv.DictReader(open(out, newline="")))
    assert (row["variant"], row["folds"], row["real_images"], row["real_exact"]) == ("sim-only", "all", "5", "1")


def test_keep_carries_the_rows_of_variants_not_trained_this_time(tmp_path):
    runs = tmp_path / "runs"
    _variant(runs, "new-one", "rgbd", [60.0], 0.5)
    real = tmp_path / "real.csv"
    _real_csv(real, {f"{runs}/new-one/train/last.pt": [(True, True), (False, False)]})
    earlier = tmp_path / "earlier.csv"
    assert _levers("collect", "--runs", str(runs), "--real", str(real), "--out", str(earlier)).returncode == 0
    with open(earlier, newline="") as fh:
        old = list(csv.DictReader(fh))
    old[0]["real_exact"] = "0"                        # a stale row of new-one: the fresh one must replace it
    old.append({**old[0], "variant": "alpha", "real_exact": "7"})
    with open(earlier, "w", newline="") as fh:
        w = csv.DictWriter(fh, list(old[0]))
        w.writeheader()
        w.writerows(old)
    out = tmp_path / "levers.csv"
    assert _levers("collect", "--runs", str(runs), "--real", str(real), "--keep", str(earlier),
                   "--out", str(out)).returncode == 0
    rows = list(csv.DictReader(open(out, newline="")))
    assert [(r["variant"], r["real_exact"]) for r in rows] == [("alpha", "7"), ("new-one", "1")]
    missing = _levers("collect", "--runs", str(runs), "--real", str(real), "--keep", str(tmp_path / "nope.csv"),
                      "--out", str(out))
    assert missing.returncode != 0 and "nope.csv" in missing.stderr
