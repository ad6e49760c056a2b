#!/usr/bin/env python3
"""docs/results/real/aqp_cornell.md from the committed eval tables and AQP metrics, beside the paper's rows.

The inputs are what ``scripts/results/aqp_real.sh`` keeps: ``aqp_eval_{exact,reference}/results.csv`` and
``results.md`` (the eval's protocol line) and ``aqp_metrics.csv`` (the optimiser's epochs).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from qfaap.fileio import atomic_write_text

HERE = Path("docs/results/real")
#: the paper's GR-ConvNet rows on Cornell (image-wise): Table I (O-ACC, AQP Q-ACC), Table IV (AQP&PQGD, N = 1),
#: Table VII (AQP&PQGD by N; N = 5)
PAPER = {"O-ACC": 96.6, "AQP": 94.2, "AQP&PQGD (N=1)": 94.9, "AQP&PQGD (N=5)": 96.1}


def _rows(path: Path) -> dict[str, dict]:
    with open(path, newline="") as fh:
        return {r["method"]: r for r in csv.DictReader(fh)}


def _pct(v: str) -> str:
    return f"{100 * float(v):.1f}"


def build(folder: Path = HERE) -> str:
    exact, ref = _rows(folder / "aqp_eval_exact" / "results.csv"), _rows(folder / "aqp_eval_reference" / "results.csv")
    protocol = (folder / "aqp_eval_exact" / "results.md").read_text().splitlines()[0]
    with open(folder / "aqp_metrics.csv", newline="") as fh:
        epochs = list(csv.DictReader(fh))
    best = max(epochs, key=lambda r: float(r["q_acc"]))
    steps = sum(int(r["steps"]) for r in epochs) if "steps" in epochs[0] else None
    lines = ["# An AQP against the GR-ConvNet authors' Cornell model, on real Cornell images", "",
             "Made by `bash scripts/results/aqp_real.sh`: the model converted by `qfaap import-weights`, the AQP "
             "optimised on pcd0100-pcd0149 (45 training images, 5 for selection) with the paper's schedule, "
             f"{len(epochs)} epochs{f', {steps} steps of batch 8' if steps else ''}, kept at epoch {best['epoch']} "
             "by validation Q-ACC; scored on the held-out pcd0150-pcd0199.", "",
             "Held out from the AQP, not from the model: the authors trained it on a random 90 % of Cornell's "
             "images (its folder is cornell-randsplit-...), about 45 of these 50 among them, so its O-ACC here "
             "(88 % exact) is not a held-out figure. The AQP never saw these images: its Q-ACC is held out.", "",
             f"The eval's protocol line: {protocol}", "", "<!-- table: aqp-real -->",
             "| row | O-ACC exact (%) | O-ACC reference (%) | Q-ACC (%) | Q-ACC-raw (%) | paper (Tables I / IV / VII) |",
             "|---|:---:|:---:|:---:|:---:|:---:|"]
    for name, r in exact.items():
        paper = PAPER.get(name, "")
        if name == "original":
            paper = f"O-ACC {PAPER['O-ACC']}"
        lines.append(f"| {name} | {_pct(r['o_acc'])} | {_pct(ref[name]['o_acc'])} | {_pct(r['q_acc'])} | "
                     f"{_pct(r['q_acc_raw'])} | {paper} |")
    lines += ["", "O-ACC is the clean images' on every row, as in the paper's tables; Q-ACC is the share of the "
                  "patch's pixels whose min-max normalised quality is above 0.5 (Q-ACC-raw: the raw quality), in "
                  "random squares of 0.1-1 of the patch's side; the noise rows are a U(0,1) patch in the same squares."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(HERE / "aqp_cornell.md"))
    args = ap.parse_args(argv)
    text = build(Path(args.out).parent)
    atomic_write_text(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
