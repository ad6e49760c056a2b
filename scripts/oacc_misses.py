#!/usr/bin/env python3
"""Why a grasp model misses the rectangle metric: its top-1 grasp on each test image, by miss kind.

O-ACC says how often the top grasp matches a ground-truth rectangle; this says
what is wrong with the others (``qfaap.metrics.miss_kind``): the angle (right
place and size), the size or offset (centre on a ground-truth grasp, IoU too
low), or the location (on no ground-truth grasp). One line per checkpoint:

    python scripts/oacc_misses.py --dataset ocid --root data/sim/test_novel_224 --split all \\
        --checkpoint runs/grconvnet/train/best.pt qfaap/shipped/assets/ggcnn/model.pt

Images are resized to each model's input size. The hit share equals the
O-ACC of ``qfaap eval`` (top-1) on the same split. Also printed: the median
ratio of predicted to ground-truth opening on ``size`` misses (the nearest
ground-truth rectangle) and the median best quality per image.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from collections import Counter
from types import SimpleNamespace

import numpy as np
import torch

from qfaap.attack.scoring import SPLIT_FALLBACK, build_split, load_attack_model, resolve_split
from qfaap.metrics import MISS_KINDS, miss_kind, top_grasp_hits


def model_misses(checkpoint: str, args) -> dict:
    """Counts of each miss kind over the split, the opening ratios of ``size`` misses, median best quality."""
    model, info = load_attack_model(checkpoint, torch.device("cpu"), channels_last=True)
    # as qfaap eval: what is not given comes from the checkpoint's training config (same held-out images)
    cfg = SimpleNamespace(**{k: None for k in SPLIT_FALLBACK}, checkpoint=checkpoint)
    cfg.dataset, cfg.root, cfg.split_mode = args.dataset, args.root, args.split_mode
    resolve_split(cfg, info)
    ds = build_split(cfg, model, args.split, augment=False)
    kinds, ratios, best_q = Counter(), [], []
    for i, h in enumerate(top_grasp_hits(model, ds, limit=args.limit)):
        pred, gt = h.grasp, np.asarray(ds[i]["rects"])
        kind = miss_kind(pred, gt)
        kinds[kind] += 1
        best_q.append(h.best_quality)
        if kind == "size":
            nearest = np.argmin(np.hypot(gt[:, 0] - pred[0, 0], gt[:, 1] - pred[0, 1]))
            ratios.append(float(pred[0, 3] / gt[nearest, 3]))
    return {"model": model.model_name, "size": model.input_size, "images": sum(kinds.values()), "kinds": kinds,
            "opening_ratio": statistics.median(ratios) if ratios else float("nan"),
            "best_q": statistics.median(best_q)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", nargs="+", required=True)
    ap.add_argument("--dataset", default="ocid")
    ap.add_argument("--root", required=True)
    ap.add_argument("--split", default="all")
    ap.add_argument("--split-mode", default="image")
    ap.add_argument("--limit", type=int, default=None, help="the first N images only")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    print("| checkpoint | model | images | " + " | ".join(MISS_KINDS) + " | opening ratio (size misses) | median best Q |")
    print("|---" * (len(MISS_KINDS) + 5) + "|")
    for ck in args.checkpoint:
        r = model_misses(ck, args)
        n = r["images"]
        cells = " | ".join(f"{r['kinds'][k]} ({100 * r['kinds'][k] / n:.0f} %)" for k in MISS_KINDS)
        print(f"| {ck} | {r['model']} {r['size']} px | {n} | {cells} | {r['opening_ratio']:.2f} | {r['best_q']:.3f} |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
