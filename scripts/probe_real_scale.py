"""Where each model's top grasp lands on the real-hand frames when they are shown at another scale.

The real-hands protocol (scripts/results/real_hands.py) squeezes each 640x480 frame whole into the model's input
(``--crop resize``), so a block is 11-26 px across, several times smaller than a Cornell object in its crop. This
probe asks whether that scale is why ``grconvnet-real`` grasps the hand there: each frame is also cut to a square
window of ``--windows`` px around the two blocks (``run-frames --roi``'s fit, then resized to the input), and
each model's top-1 grasp (no policy: the raw network, exact decoding) is judged by the frame's truth (on the hand
or arm, the held block, the free block, elsewhere). The window is centred on the blocks, so it also shows less of
the arm: the probe tells scale and framing apart only partly.

    python scripts/probe_real_scale.py --data ../data/dexycb-dev-full --checkpoint grconvnet grconvnet-real
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
for extra in (REPO, REPO / "scripts" / "results"):   # run as a file from any folder: the checkout's qfaap
    if str(extra) not in sys.path:
        sys.path.insert(0, str(extra))

import real_hands as rh  # noqa: E402  (the protocol's frames and truth)

from qfaap.data.io import inpaint_depth  # noqa: E402
from qfaap.grasp import decode_grasps  # noqa: E402
from qfaap.models import load_checkpoint  # noqa: E402
from qfaap.policy.frames import fit_frame  # noqa: E402
from qfaap.shipped.registry import resolve_model_files  # noqa: E402

WHOLE = 0          # --windows value for the whole frame, as --crop resize
NEAR_PX = 3        # a grasp centre within this many recorded pixels of a block is on it
PLACES = ("hand or arm", "held block", "free block", "elsewhere", "no grasp")


def block_window(truth: rh.Truth, width: int, height: int, side: int) -> tuple[int, int, int, int]:
    """``(x, y, w, h)``: a ``side`` px square (at most the frame's height) centred on the blocks, inside the frame."""
    if side == WHOLE:
        return 0, 0, width, height
    side = min(side, width, height)
    pts = [np.argwhere(m) for m in truth.blocks.values() if m.any()]
    cy, cx = np.concatenate(pts).mean(axis=0) if pts else (height / 2, width / 2)
    x = int(np.clip(round(cx - side / 2), 0, width - side))
    y = int(np.clip(round(cy - side / 2), 0, height - side))
    return x, y, side, side


def place_of(u: int, v: int, truth: rh.Truth) -> str:
    """What a grasp centre at recorded pixel ``(u, v)`` lies on."""
    for name, mask in truth.blocks.items():
        if mask[max(v - NEAR_PX, 0):v + NEAR_PX + 1, max(u - NEAR_PX, 0):u + NEAR_PX + 1].any():
            return "held block" if truth.held.get(name) else "free block"
    return "hand or arm" if truth.person[v, u] else "elsewhere"


def top_grasp_place(model, frame: rh.RealFrame, truth: rh.Truth, roi: tuple[int, int, int, int]) -> str:
    """Where ``model``'s top-1 grasp on the ``roi`` of ``frame``, resized to its input, lands."""
    size = model.input_size
    rgb, depth, _ = fit_frame(frame.rgb, frame.depth, size, "resize", roi=roi)
    image = torch.from_numpy(np.ascontiguousarray(rgb, dtype=np.float32) / 255.0).permute(2, 0, 1)[None]
    depth_t = torch.from_numpy(inpaint_depth(np.nan_to_num(depth).astype(np.float32)))[None, None]
    maps = model.predict(image if model.modality != "depth" else None, depth_t if model.modality != "rgb" else None)
    grasps = decode_grasps(*maps, width_scale=size / 2, k=1)[0]
    if not len(grasps):
        return "no grasp"
    x, y, w, h = roi
    u = min(int(x + grasps[0][0] * w / size), frame.rgb.shape[1] - 1)
    v = min(int(y + grasps[0][1] * h / size), frame.rgb.shape[0] - 1)
    return place_of(u, v, truth)


def probe(frames: list[rh.RealFrame], models: dict[str, object], windows: list[int]) -> list[dict]:
    """A row per (window, model): how many frames' top grasps land on each place."""
    counts = {(w, name): dict.fromkeys(PLACES, 0) for w in windows for name in models}
    for frame in frames:
        truth = rh.truth_of(frame)
        height, width = frame.rgb.shape[:2]
        for side in windows:
            roi = block_window(truth, width, height, side)
            for name, model in models.items():
                counts[(side, name)][top_grasp_place(model, frame, truth, roi)] += 1
    return [{"window": "whole frame" if side == WHOLE else f"{side} px", "model": name, "frames": len(frames),
             **places} for (side, name), places in counts.items()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", nargs="+", type=Path, required=True, help="development-view frames (dexycb-dev layout)")
    ap.add_argument("--checkpoint", nargs="+", default=["grconvnet", "grconvnet-real"],
                    help="checkpoints or shipped model names")
    ap.add_argument("--windows", nargs="+", type=int, default=[WHOLE, 448, 224],
                    help="window sides in recorded pixels (0: the whole frame)")
    ap.add_argument("--depth-scale", type=float, default=0.001)
    ap.add_argument("--max-frames", type=int, default=0)
    args = ap.parse_args(argv)
    frames = rh.load_frames(args.data, args.depth_scale, args.max_frames)
    models = {name: load_checkpoint(resolve_model_files(name, None, needs_patch=False)[0])[0].eval()
              for name in args.checkpoint}
    rows = probe(frames, models, args.windows)
    print("| window | model | frames | " + " | ".join(PLACES) + " |")
    print("|---|---|---|" + "---|" * len(PLACES))
    for r in rows:
        print(f"| {r['window']} | {r['model']} | {r['frames']} | " + " | ".join(str(r[p]) for p in PLACES) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
