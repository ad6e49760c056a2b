#!/usr/bin/env python3
"""O-ACC on real Cornell images under both protocols, and which protocol difference decides each image.

For every checkpoint: the top-1 grasp of each image under ``exact`` (qfaap's decoding and metric) and
``reference`` (the GR-ConvNet / QFAAP authors' evaluation code), and, for each of the four ways the two
differ, the images whose outcome that difference alone flips (reference with that one choice replaced by
exact's). With ``--authors FILE.json`` (``{"pcd0100": true, ...}``: the authors' own evaluate.py run on the
same images, outside qfaap) it also lists the images where ``reference`` and their code disagree. Writes a
markdown report; the per-image outcomes go to a CSV beside it::

    python scripts/real_cornell.py --root data/cornell_dev --checkpoint grconvnet_ch16.pt \\
        --authors runs/authors_dev.json --out docs/results/real/cornell_dev.md

Real Cornell images pcd0150-pcd0199 are a held-out test: score them once, for the card and docs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from qfaap.data import build_dataset
from qfaap.fileio import atomic_write_text, write_csv
from qfaap.grasp import (REFERENCE_BORDER, REFERENCE_WIDTH_SCALE, fold_angle, gaussian_blur, peak_pixels,
                         smooth_maps)
from qfaap.metrics import grasp_success
from qfaap.models.checkpoint import load_checkpoint
from qfaap.runtime.precision import network

#: the four ways reference differs from exact: (name, what reference does, what exact does)
DIFFERENCES = [
    ("width", "width map x 150", "width map x S/2 (the label scale)"),
    ("angle", "blur of the raw angle map", "blur of cos 2a / sin 2a"),
    ("border", "peak >= 20 px inside the image", "global peak"),
    ("iou", "rasterised IoU", "exact polygon IoU"),
]


def top_grasp(maps, size: int, *, width: str, angle: str, border: str) -> np.ndarray:
    """The top-1 grasp ``(n, 5)`` with each decoding choice set to ``reference`` or ``exact``."""
    q, cos, sin, w = (m.float() for m in maps)
    qs, ang_exact, open_exact = smooth_maps(q, cos, sin, w, width_scale=size / 2)
    ang = gaussian_blur(0.5 * torch.atan2(sin, cos), 2.0) if angle == "reference" else ang_exact
    opening = gaussian_blur(w * REFERENCE_WIDTH_SCALE, 1.0) if width == "reference" else open_exact
    peaks = peak_pixels(qs, k=1, min_distance=20, threshold=0.2,
                        border=REFERENCE_BORDER if border == "reference" else 0)[0]
    if not len(peaks):
        return np.zeros((0, 5))
    r, c = int(peaks[0, 0]), int(peaks[0, 1])
    o = float(opening[0, 0, r, c])
    return np.array([[c, r, float(fold_angle(float(ang[0, 0, r, c]))), o, o / 2]])


def hit(grasp: np.ndarray, gt: np.ndarray, iou: str) -> bool:
    """The rectangle metric with the IoU choice set to ``reference`` (rasterised) or ``exact``."""
    return grasp_success(grasp, gt, protocol=iou)


def image_outcomes(model, item) -> dict[str, bool]:
    """exact, reference, and reference with each difference replaced by exact's choice."""
    size = item["rgb"].shape[-1]
    with torch.inference_mode():
        maps = network(model, item["rgb"][None], item["depth"][None], precision="fp32")
    gt = np.asarray(item["rects"])
    ref = dict(width="reference", angle="reference", border="reference", iou="reference")
    out = {}
    for label, choice in [("exact", {k: "exact" for k in ref}), ("reference", ref),
                          *((f"reference, {d} as exact", {**ref, d: "exact"}) for d, _, _ in DIFFERENCES)]:
        g = top_grasp(maps, size, width=choice["width"], angle=choice["angle"], border=choice["border"])
        out[label] = hit(g, gt, choice["iou"])
    return out


def _pct(n: int, total: int) -> str:
    return f"{n}/{total} ({100 * n / total:.0f} %)" if total else "-"


def report(name: str, root: str, rows: list[dict], authors: dict[str, bool] | None) -> str:
    """The markdown report of one checkpoint's per-image outcomes."""
    n = len(rows)
    lines = [f"## {name} on {root} ({n} images)", "", "<!-- table: oacc -->",
             "| protocol | O-ACC |", "|---|---|",
             f"| exact (qfaap) | {_pct(sum(r['exact'] for r in rows), n)} |",
             f"| reference (the authors' decoding and metric, in qfaap) | {_pct(sum(r['reference'] for r in rows), n)} |"]
    if authors is not None:
        scored = [r for r in rows if r["id"] in authors]
        lines.append(f"| the authors' evaluate.py, run outside qfaap | {_pct(sum(authors[r['id']] for r in scored), len(scored))} |")
        differ = [r["id"] for r in scored if authors[r["id"]] != r["reference"]]
        lines += ["", f"reference against the authors' code, image by image: {len(scored) - len(differ)} of "
                      f"{len(scored)} agree" + (f"; they differ on {', '.join(differ)}" if differ else "") + "."]
    lines += ["", "What each difference changes (reference with that one choice made as exact does):", "",
              "<!-- table: differences -->", "| difference | reference | exact | images it flips | of them, exact's choice hits |",
              "|---|---|---|---|---|"]
    for d, ref_text, exact_text in DIFFERENCES:
        key = f"reference, {d} as exact"
        flipped = [r for r in rows if r[key] != r["reference"]]
        gains = [r["id"] for r in flipped if r[key]]
        lines.append(f"| {d} | {ref_text} | {exact_text} | {len(flipped)}"
                     f"{' (' + ', '.join(r['id'] for r in flipped) + ')' if flipped else ''} | {len(gains)} |")
    return "\n".join(lines)


OUTCOMES = ["exact", "reference", *(f"reference, {d} as exact" for d, _, _ in DIFFERENCES)]


def measure(args) -> list[dict]:
    """Each checkpoint's per-image outcomes on ``args.root`` (rows of the CSV)."""
    rows = []
    where = args.root + (f" ({args.ids[0]}-{args.ids[1]})" if args.ids else "")
    for ck in args.checkpoint:
        # the path as given: several runs' last.pt stay apart, and a checkpoint's label does not depend on the others
        label = Path(ck).as_posix()
        model, _ = load_checkpoint(ck)
        ds = build_dataset("cornell", args.root, split="all", modality=model.modality, input_size=model.input_size)
        for i in range(len(ds)):
            item = ds[i]
            if args.ids and not args.ids[0] <= item["id"] <= args.ids[1]:
                continue
            rows.append({"checkpoint": label, "images": where, "id": item["id"],
                         **image_outcomes(model, item)})
    return rows


def _read_rows(path: Path) -> list[dict]:
    import csv

    with open(path, newline="") as fh:
        return [{**r, **{k: r[k] == "True" for k in OUTCOMES}} for r in csv.DictReader(fh)]


def write_report(rows: list[dict], authors: dict | None, out: Path, made_by: str) -> str:
    """The markdown report of ``rows`` (grouped by checkpoint, in order) written to ``out``; returns it."""
    sections = []
    for ck in dict.fromkeys(r["checkpoint"] for r in rows):
        mine = [r for r in rows if r["checkpoint"] == ck]
        sections.append(report(ck, mine[0]["images"], mine, authors))
    text = ("# O-ACC on real Cornell images, exact and reference protocols\n\n"
            f"Made by `{made_by}`.\n\n" + "\n\n".join(sections) + "\n")
    atomic_write_text(out, text)
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", help="a folder of Cornell files (pcdXXXXr.png, d.tiff, cpos.txt)")
    ap.add_argument("--checkpoint", nargs="+")
    ap.add_argument("--ids", nargs=2, metavar=("FIRST", "LAST"), default=None,
                    help="score only the images whose id lies in [FIRST, LAST], e.g. pcd0100 pcd0149")
    ap.add_argument("--from-csv", default=None, help="rebuild the report from a CSV this script wrote (no model)")
    ap.add_argument("--authors", default=None, help="JSON of the authors' per-image outcomes on the same images")
    ap.add_argument("--out", required=True, help="the markdown report (the CSV goes beside it)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    authors = json.loads(Path(args.authors).read_text()) if args.authors else None
    out = Path(args.out)
    made_by_file = out.with_suffix(".made_by.txt")
    if args.from_csv:
        rows = _read_rows(Path(args.from_csv))
        made_by = made_by_file.read_text().strip() if made_by_file.is_file() else "scripts/real_cornell.py"
    else:
        if not args.root or not args.checkpoint:
            ap.error("--root and --checkpoint are needed (or --from-csv)")
        torch.set_num_threads(args.threads)
        rows = measure(args)
        made_by = "python scripts/real_cornell.py " + " ".join(argv if argv is not None else sys.argv[1:])
        write_csv(out.with_suffix(".csv"), rows)
        atomic_write_text(made_by_file, made_by + "\n")
    print(write_report(rows, authors, out, made_by))
    return 0


if __name__ == "__main__":
    sys.exit(main())
