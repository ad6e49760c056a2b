"""Copy a trained model and AQP into qfaap/assets/ with a card of commands and measured metrics.

    python scripts/ship_default.py --checkpoint runs/default/train/best.pt \
        --patch runs/default/aqp/aqp_best.png --eval runs/default/eval/results.csv \
        --trials runs/default/nd-acc runs/default/ch-rate --commands scripts/train_default.sh

Optimiser and RNG state are dropped (the shipped file holds the weights and
how they were made); absolute paths are replaced by the dataset folder name.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
from pathlib import Path

import torch

from qfaap.fileio import atomic_torch_save, atomic_write_text
from qfaap.models.checkpoint import load_checkpoint
from qfaap.quickstart import ASSETS, DEFAULT_CARD, DEFAULT_CHECKPOINT, DEFAULT_PATCH

KEEP = ("format", "format_version", "model_name", "model_kwargs", "modality", "in_channels", "input_size",
        "train_config", "metrics", "state_dict")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--patch", type=Path, required=True)
    ap.add_argument("--eval", type=Path, nargs="*", default=[], help="results.csv of qfaap eval runs")
    ap.add_argument("--trials", type=Path, nargs="*", default=[], help="sim-trials run folders")
    ap.add_argument("--commands", type=Path, required=True)
    ap.add_argument("--note", default="")
    args = ap.parse_args()

    load_checkpoint(args.checkpoint)  # validates (weights_only=True) before anything is copied
    data = torch.load(args.checkpoint, map_location="cpu", weights_only=True)
    shipped = {k: data[k] for k in KEEP if k in data}
    cfg = dict(shipped.get("train_config") or {})
    for key in ("root", "out"):
        if cfg.get(key):
            cfg[key] = Path(cfg[key]).name
    shipped["train_config"] = cfg
    ASSETS.mkdir(exist_ok=True)
    atomic_torch_save(shipped, DEFAULT_CHECKPOINT)
    shutil.copyfile(args.patch, DEFAULT_PATCH)

    metrics = {"O-ACC (held-out, training run)": round(float(data.get("metrics", {}).get("o_acc", float("nan"))), 3)}
    evals = []
    for path in args.eval:
        with open(path) as fh:
            evals.append({"file": path.parent.name, "rows": list(csv.DictReader(fh))})
    trials = {}
    for folder in args.trials:
        trials[folder.name] = (folder / "table.md").read_text() if (folder / "table.md").is_file() else ""
    card = {
        "model": {k: shipped[k] for k in ("model_name", "modality", "input_size") if k in shipped},
        "train_config": cfg,
        "commands": args.commands.read_text(),
        "metrics": metrics,
        "eval": evals,
        "trials": trials,
        "note": args.note,
    }
    atomic_write_text(DEFAULT_CARD, json.dumps(card, indent=1) + "\n")
    size = sum(p.stat().st_size for p in (DEFAULT_CHECKPOINT, DEFAULT_PATCH, DEFAULT_CARD))
    print(f"shipped {DEFAULT_CHECKPOINT.name}, {DEFAULT_PATCH.name}, {DEFAULT_CARD.name}: {size / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
