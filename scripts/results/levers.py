#!/usr/bin/env python3
"""The sim-to-real levers table (scripts/results/sim2real.sh): one row per variant, its real-image and simulator
O-ACC side by side.

    python scripts/results/levers.py collect --runs runs/results/sim2real --real docs/results/sim2real/real_dev.csv \\
        --out docs/results/sim2real/levers.csv
    python scripts/results/levers.py report --csv docs/results/sim2real/levers.csv --out docs/results/sim2real/levers.md

``collect`` reads each variant's folder (``what.txt``, ``train/config.yaml`` and ``metrics.csv``,
``eval_sim/results.csv``, ``eval_val/results.csv``) and the per-image CSV of ``scripts/real_cornell.py``; a blend's
folder holds only ``train/last.pt`` (scripts/blend_weights.py), whose ``blend`` record names the fine-tuned run
that gives its settings and cost. ``report`` needs only the CSV, so regenerate.sh can rebuild the table from what
is committed.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import yaml

from qfaap.errors import QfaapError
from qfaap.fileio import atomic_write_text, write_csv
from qfaap.shipped.cards import eval_o_acc
from qfaap.trials.stats import wilson_interval

COLUMNS = ["variant", "what", "modality", "channels", "steps", "real_images", "real_exact", "real_reference", "sim_images",
           "sim_o_acc", "val_images", "val_o_acc", "train_minutes", "mix"]


def _real_counts(real_csv: Path) -> dict[str, tuple[int, int, int]]:
    """``{checkpoint label: (images, exact hits, reference hits)}`` from real_cornell.py's CSV."""
    out: dict[str, list[int]] = {}
    with open(real_csv, newline="") as fh:
        for r in csv.DictReader(fh):
            n = out.setdefault(r["checkpoint"], [0, 0, 0])
            n[0] += 1
            n[1] += r["exact"] == "True"
            n[2] += r["reference"] == "True"
    return {k: (v[0], v[1], v[2]) for k, v in out.items()}


def _train_minutes(metrics_csv: Path) -> float:
    """Wall time of a training run: the sum of its epochs' seconds (scoring included)."""
    with open(metrics_csv, newline="") as fh:
        return round(sum(float(r["seconds"]) for r in csv.DictReader(fh)) / 60, 1)


def _training_folder(folder: Path) -> Path:
    """The run folder whose config and cost a variant reports: its own, or a blend's fine-tuned run (a variant
    beside it, found by name so the record's path need not be valid from here)."""
    train = folder / "train"
    if (train / "config.yaml").is_file():
        return train
    import torch

    blend = torch.load(train / "last.pt", weights_only=True, map_location="cpu").get("blend")
    if not blend:
        raise SystemExit(f"error: {train} has no config.yaml and its last.pt is not a blend")
    return folder.parent / Path(blend["tuned"]).parent.parent.name / "train"


def collect(runs: Path, real_csv: Path) -> list[dict]:
    """One row per variant folder under ``runs`` that has been scored on both sides."""
    real = _real_counts(real_csv)
    rows = []
    for folder in sorted(p for p in runs.iterdir() if (p / "what.txt").is_file()):
        label = next((k for k in real if Path(k).parent.parent.name == folder.name), None)
        if label is None:
            raise SystemExit(f"error: {real_csv} has no images of {folder.name}'s checkpoint")
        train = _training_folder(folder)
        cfg = yaml.safe_load((train / "config.yaml").read_text())
        images, exact, reference = real[label]
        sim_o_acc, sim_images = eval_o_acc(folder / "eval_sim")
        val_o_acc, val_images = eval_o_acc(folder / "eval_val")
        rows.append({"variant": folder.name, "what": (folder / "what.txt").read_text().strip(),
                     "modality": cfg["modality"], "channels": cfg["channel_size"],
                     "steps": cfg["epochs"] * cfg["batches_per_epoch"],
                     "real_images": images, "real_exact": exact, "real_reference": reference,
                     "sim_images": sim_images, "sim_o_acc": round(sim_o_acc, 4),
                     "val_images": val_images, "val_o_acc": round(val_o_acc, 4),
                     "train_minutes": _train_minutes(train / "metrics.csv"), "mix": " ".join(cfg.get("mix") or [])})
    return rows


def _rate(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{100 * k / n:.0f} % [{100 * lo:.0f}-{100 * hi:.0f}] ({k}/{n})"


def _share(o_acc: str, images: str) -> str:
    """A rate given as O-ACC and image count (an eval's results.csv)."""
    n = int(images)
    return _rate(round(float(o_acc) * n), n)


def report(rows: list[dict]) -> str:
    """The Markdown table of the variants."""
    lines = ["# Sim-to-real levers, GR-ConvNet at 224 px", "",
             "Made by `bash scripts/results/sim2real.sh`; the variants trained from scratch share one budget "
             "(16 channels, 600 steps). Real: Cornell "
             "pcd0130-pcd0149 (development images no variant trains on), top-1 grasp, exact and reference "
             "protocols. Sim novel: the shipped card's 40 clutter scenes of novel objects; sim val: 160 clutter "
             "scenes of training objects (make-dataset seed 3000) that no variant trains on (both exact). "
             "% [Wilson 95 %] (k/n). Cost: the training run's wall time on 2 CPU cores (fp32), its "
             "per-epoch scoring included (a blend: its fine-tuned run's; blending takes seconds).", "",
             "<!-- table: levers -->",
             "| variant | what | input | channels | steps | real O-ACC exact | real O-ACC reference | sim novel O-ACC | "
             "sim val O-ACC | cost (min) |",
             "|---|---|:---:|:---:|:---:|:---:|:---:|:---:|:---:|:---:|"]
    for r in rows:
        lines.append(f"| {r['variant']} | {r['what']} | {r['modality']} | {r['channels']} | {r['steps']} | "
                     f"{_rate(int(r['real_exact']), int(r['real_images']))} | "
                     f"{_rate(int(r['real_reference']), int(r['real_images']))} | "
                     f"{_share(r['sim_o_acc'], r['sim_images'])} | {_share(r['val_o_acc'], r['val_images'])} | "
                     f"{r['train_minutes']} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="the CSV from the variants' run folders")
    c.add_argument("--runs", type=Path, required=True)
    c.add_argument("--real", type=Path, required=True, help="real_cornell.py's per-image CSV")
    c.add_argument("--out", type=Path, required=True)
    r = sub.add_parser("report", help="the Markdown from the CSV")
    r.add_argument("--csv", type=Path, required=True)
    r.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.cmd == "collect":
        try:
            rows = collect(args.runs, args.real)
        except QfaapError as exc:       # a variant folder without its eval run
            print(f"error: {exc}", file=sys.stderr)
            return 2
        write_csv(args.out, [{k: row[k] for k in COLUMNS} for row in rows])
    else:
        with open(args.csv, newline="") as fh:
            atomic_write_text(args.out, report(list(csv.DictReader(fh))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
