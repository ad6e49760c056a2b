#!/usr/bin/env python3
"""The sim-to-real levers table (scripts/results/sim2real.sh): one row per variant, its real-image and simulator
O-ACC side by side.

    python scripts/results/levers.py collect --runs runs/results/sim2real --real docs/results/sim2real/real_dev.csv \\
        --out docs/results/sim2real/levers.csv
    python scripts/results/levers.py report --csv docs/results/sim2real/levers.csv --out docs/results/sim2real/levers.md

``collect`` reads each variant's folder (``what.txt``, ``train/config.yaml`` and ``metrics.csv``,
``eval_sim/results.csv``, ``eval_val/results.csv``) and the per-image CSVs of ``scripts/real_cornell.py``; a blend's
folder holds only ``train/last.pt`` (scripts/blend_weights.py), whose ``blend`` record names the fine-tuned run
that gives its settings and cost. With ``--folds`` the folders ``NAME.fold-A``, ``NAME.fold-B`` ... of a
cross-validated variant (scripts/results/sim2real_kfold.sh) become one row: each fold's model scored on the real
images it did not train on, the counts and costs summed. ``report`` needs only the CSV, so regenerate.sh can
rebuild the table from what is committed.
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
#: the cross-validated table's extra columns: the depth the variant read, its folds, and the precision its training
#: ran in (empty in rows from before the column: fp32)
KFOLD_COLUMNS = COLUMNS + ["depth", "folds", "precision"]
FOLD_MARK = ".fold-"


def _real_counts(real_csvs: list[Path]) -> dict[str, tuple[int, int, int]]:
    """``{checkpoint label: (images, exact hits, reference hits)}`` from real_cornell.py's CSVs."""
    out: dict[str, list[int]] = {}
    for real_csv in real_csvs:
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


def collect(runs: Path, real_csvs: list[Path]) -> list[dict]:
    """One row per variant folder under ``runs`` that has been scored on both sides."""
    real = _real_counts(real_csvs)
    rows = []
    for folder in sorted(p for p in runs.iterdir() if (p / "what.txt").is_file()):
        label = next((k for k in real if Path(k).parent.parent.name == folder.name), None)
        if label is None:
            raise SystemExit(f"error: {', '.join(map(str, real_csvs))} has no images of {folder.name}'s checkpoint")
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
                     "train_minutes": _train_minutes(train / "metrics.csv"), "mix": " ".join(cfg.get("mix") or []),
                     "depth": cfg.get("depth_kind", "distance") if cfg["modality"] != "rgb" else "-",
                     "precision": cfg.get("precision", "fp32")})
    return rows


def kept_rows(earlier_csv: Path, rows: list[dict]) -> list[dict]:
    """``rows`` and the rows of ``earlier_csv`` whose variant ``rows`` lacks, in the run folders' order."""
    if not earlier_csv.is_file():
        raise SystemExit(f"error: --keep {earlier_csv}: no such file")
    with open(earlier_csv, newline="") as fh:
        earlier = list(csv.DictReader(fh))
    fresh = {r["variant"] for r in rows}
    return sorted(rows + [r for r in earlier if r["variant"] not in fresh], key=lambda r: r["variant"] + FOLD_MARK)


def combine_folds(rows: list[dict]) -> list[dict]:
    """One row per cross-validated variant: its folds' real, simulator and cost figures summed (the real images
    of the folds are disjoint, so the sum is every development image once); a variant needs two folds or more,
    unless it trained on no real image (its one fold ``all`` is scored on every development image)."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        name, mark, fold = r["variant"].partition(FOLD_MARK)
        if not mark:
            raise SystemExit(f"error: {r['variant']} is not a fold folder (NAME{FOLD_MARK}X)")
        groups.setdefault(name, []).append({**r, "fold": fold})
    out = []
    for name, folds in groups.items():
        if len(folds) < 2 and folds[0]["fold"] != "all":
            raise SystemExit(f"error: {name} has only fold {folds[0]['fold']}; a cross-validated row needs them all")
        row = {**folds[0], "variant": name, "folds": "+".join(f["fold"] for f in folds)}
        for key in ("real_images", "real_exact", "real_reference", "sim_images", "val_images"):
            row[key] = sum(int(f[key]) for f in folds)
        for key, n in (("sim_o_acc", "sim_images"), ("val_o_acc", "val_images")):
            row[key] = round(sum(float(f[key]) * int(f[n]) for f in folds) / row[n], 4)
        row["train_minutes"] = round(sum(float(f["train_minutes"]) for f in folds), 1)
        row["mix"] = " | ".join(f["mix"] for f in folds)
        out.append(row)
    return out


def _rate(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{100 * k / n:.0f} % [{100 * lo:.0f}-{100 * hi:.0f}] ({k}/{n})"


def _share(o_acc: str, images: str) -> str:
    """A rate given as O-ACC and image count (an eval's results.csv)."""
    n = int(images)
    return _rate(round(float(o_acc) * n), n)


KFOLD_INTRO = (
    "Made by `bash scripts/results/sim2real_kfold.sh` (issue 37): every variant is trained twice, once on "
    "pcd0100-pcd0124 and once on pcd0125-pcd0149 (each with the simulator's images), and each model is scored on "
    "the 25 development images it did not train on, so real O-ACC counts every one of pcd0100-pcd0149 once "
    "(a variant with no real image, folds \"all\", trains once and is scored on all 50). "
    "depth: what the depth channel holds (height: above the table fitted to each crop, qfaap.models.depth). "
    "Sim novel and sim val as in the table above, over both folds' models (2 x 40 and 2 x 160 judgements). "
    "% [Wilson 95 %] (k/n). Cost: both folds' training, on 2 CPU cores (fp32; \"bf16\": bf16 autocast on a CPU "
    "with AVX-512-BF16, about 3 times faster). pcd0150-pcd0199 are not scored here.")


def report(rows: list[dict], *, kfold: bool = False) -> str:
    """The Markdown table of the variants (``kfold``: the cross-validated table, with its depth column)."""
    if kfold:
        lines = ["# Sim-to-real levers with the shared depth, 2-fold over pcd0100-pcd0149", "", KFOLD_INTRO, "",
                 "<!-- table: levers-kfold -->",
                 "| variant | what | input | depth | channels | steps | real O-ACC exact | real O-ACC reference | "
                 "sim novel O-ACC | sim val O-ACC | cost (min) |",
                 "|---|---|:---:|:---:|:---:|:---:|:---:|:---:|:---:|:---:|:---:|"]
        for r in rows:
            lines.append(f"| {r['variant']} | {r['what']} | {r['modality']} | {r['depth']} | {r['channels']} | "
                         f"{r['steps']} | {_rate(int(r['real_exact']), int(r['real_images']))} | "
                         f"{_rate(int(r['real_reference']), int(r['real_images']))} | "
                         f"{_share(r['sim_o_acc'], r['sim_images'])} | "
                         f"{_share(r['val_o_acc'], r['val_images'])} | {r['train_minutes']}"
                         f"{' (bf16)' if r.get('precision') == 'bf16' else ''} |")
        return "\n".join(lines) + "\n"
    lines = ["# Sim-to-real levers, GR-ConvNet at 224 px", "",
             "Made by `bash scripts/results/sim2real.sh`; the variants trained from scratch share one budget "
             "(16 channels, 600 steps). Real: Cornell "
             "pcd0130-pcd0149 (development images no variant trains on), top-1 grasp, exact and reference "
             "protocols. Sim novel: the shipped card's 40 clutter scenes of novel objects; sim val: 160 clutter "
             "scenes of training objects (make-dataset seed 3000) that no variant trains on (both exact). "
             "% [Wilson 95 %] (k/n). Cost: the training run's wall time on 2 CPU cores (fp32), its "
             "per-epoch scoring included (a blend: its fine-tuned run's; blending takes seconds). The depth of "
             "every RGB-D row here is the stored depth minus its mean (depth_kind distance); the levers with "
             "the shared height depth, cross-validated over pcd0100-pcd0149, are in levers_kfold.md.", "",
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
    c.add_argument("--real", type=Path, nargs="+", required=True, help="real_cornell.py's per-image CSV(s)")
    c.add_argument("--folds", action="store_true", help="the folders are folds (NAME.fold-X): one row per NAME")
    c.add_argument("--keep", type=Path, help="an earlier CSV of this table: its rows of variants with no folder "
                                             "under --runs stay (a run that trains one new variant)")
    c.add_argument("--out", type=Path, required=True)
    r = sub.add_parser("report", help="the Markdown from the CSV")
    r.add_argument("--csv", type=Path, required=True)
    r.add_argument("--kfold", action="store_true", help="the cross-validated table (a CSV of collect --folds)")
    r.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.cmd == "collect":
        try:
            rows = collect(args.runs, args.real)
        except QfaapError as exc:       # a variant folder without its eval run
            print(f"error: {exc}", file=sys.stderr)
            return 2
        columns = KFOLD_COLUMNS if args.folds else COLUMNS
        rows = [{k: row[k] for k in columns} for row in (combine_folds(rows) if args.folds else rows)]
        write_csv(args.out, kept_rows(args.keep, rows) if args.keep else rows)
    else:
        with open(args.csv, newline="") as fh:
            atomic_write_text(args.out, report(list(csv.DictReader(fh)), kfold=args.kfold))
    return 0


if __name__ == "__main__":
    sys.exit(main())
