#!/usr/bin/env python3
"""The sim-to-real levers table (scripts/results/sim2real.sh): one row per variant, its real-image and simulator
O-ACC side by side.

    python scripts/results/levers.py collect --runs runs/results/sim2real --real docs/results/sim2real/real_dev.csv \\
        --out docs/results/sim2real/levers.csv
    python scripts/results/levers.py report --csv docs/results/sim2real/levers.csv --out docs/results/sim2real/levers.md

``collect`` reads each variant's folder (``what.txt``, ``train/config.yaml``, ``eval_sim/results.csv``) and the
per-image CSV of ``scripts/real_cornell.py``; ``report`` needs only the CSV, so regenerate.sh can rebuild the
table from what is committed.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import yaml

from qfaap.fileio import atomic_write_text, write_csv
from qfaap.trials.stats import wilson_interval

COLUMNS = ["variant", "what", "modality", "steps", "real_images", "real_exact", "real_reference", "sim_images",
           "sim_o_acc", "train_minutes", "mix"]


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


def _sim_row(results_csv: Path) -> tuple[int, float]:
    with open(results_csv, newline="") as fh:
        row = next(r for r in csv.DictReader(fh) if r["method"] == "original")
    return int(row["images"]), float(row["o_acc"])


def _train_minutes(metrics_csv: Path) -> float:
    """Wall time of a training run: the sum of its epochs' seconds (scoring included)."""
    with open(metrics_csv, newline="") as fh:
        return round(sum(float(r["seconds"]) for r in csv.DictReader(fh)) / 60, 1)


def collect(runs: Path, real_csv: Path) -> list[dict]:
    """One row per variant folder under ``runs`` that has been scored on both sides."""
    real = _real_counts(real_csv)
    rows = []
    for folder in sorted(p for p in runs.iterdir() if (p / "what.txt").is_file()):
        label = next((k for k in real if Path(k).parent.parent.name == folder.name), None)
        if label is None:
            raise SystemExit(f"error: {real_csv} has no images of {folder.name}'s checkpoint")
        cfg = yaml.safe_load((folder / "train" / "config.yaml").read_text())
        images, exact, reference = real[label]
        sim_images, sim_o_acc = _sim_row(folder / "eval_sim" / "results.csv")
        rows.append({"variant": folder.name, "what": (folder / "what.txt").read_text().strip(),
                     "modality": cfg["modality"], "steps": cfg["epochs"] * cfg["batches_per_epoch"],
                     "real_images": images, "real_exact": exact, "real_reference": reference,
                     "sim_images": sim_images, "sim_o_acc": round(sim_o_acc, 4),
                     "train_minutes": _train_minutes(folder / "train" / "metrics.csv"), "mix": " ".join(cfg.get("mix") or [])})
    return rows


def _rate(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{100 * k / n:.0f} % [{100 * lo:.0f}-{100 * hi:.0f}] ({k}/{n})"


def report(rows: list[dict]) -> str:
    """The Markdown table of the variants."""
    lines = ["# Sim-to-real levers, GR-ConvNet 16 channels at 224 px", "",
             "Made by `bash scripts/results/sim2real.sh`; every variant has the same budget. Real: Cornell "
             "pcd0130-pcd0149 (development images no variant trains on), top-1 grasp, exact and reference "
             "protocols. Simulator: the shipped card's 40 clutter scenes of novel objects (exact). "
             "% [Wilson 95 %] (k/n). Cost: the training run's wall time on 2 CPU cores (fp32), its "
             "per-epoch scoring included.", "", "<!-- table: levers -->",
             "| variant | what | input | steps | real O-ACC exact | real O-ACC reference | sim O-ACC | cost (min) |",
             "|---|---|:---:|:---:|:---:|:---:|:---:|:---:|"]
    for r in rows:
        sim_k = round(float(r["sim_o_acc"]) * int(r["sim_images"]))
        lines.append(f"| {r['variant']} | {r['what']} | {r['modality']} | {r['steps']} | "
                     f"{_rate(int(r['real_exact']), int(r['real_images']))} | "
                     f"{_rate(int(r['real_reference']), int(r['real_images']))} | "
                     f"{_rate(sim_k, int(r['sim_images']))} | {r['train_minutes']} |")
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
        write_csv(args.out, [{k: row[k] for k in COLUMNS} for row in collect(args.runs, args.real)])
    else:
        with open(args.csv, newline="") as fh:
            atomic_write_text(args.out, report(list(csv.DictReader(fh))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
