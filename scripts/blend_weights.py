#!/usr/bin/env python3
"""A weight-space blend of a model and its fine-tuned copy: ``(1 - alpha) * base + alpha * tuned``.

Fine-tuning on a new domain (real images) moves a network away from what it did well (the simulator's novel
objects); interpolating the fine-tuned weights with the ones they started from often keeps much of both
(WiSE-FT, Wortsman et al., CVPR 2022). Both checkpoints must hold the same architecture, modality and input
size, except that an rgb base may blend with an rgbd copy fine-tuned from it by ``train-model --init`` (the base
is widened as ``--init`` widens it: zero depth filters, so a blend with alpha 0 is the rgb model). Every
floating-point tensor is interpolated (BatchNorm statistics included) and integer buffers are the tuned model's. The output is an ordinary qfaap checkpoint with a ``blend`` record (both files' SHA-256 and
alpha) and no optimiser state::

    python scripts/blend_weights.py --base qfaap/shipped/assets/grconvnet/model.pt \\
        --tuned runs/results/sim2real/default-real/train/last.pt --alpha 0.5 --out blend_0.5.pt
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # run as a file from any folder: the checkout's qfaap
    sys.path.insert(0, str(REPO))

from qfaap.errors import CheckpointError, QfaapError
from qfaap.fileio import atomic_torch_save, sha256_file
from qfaap.models.checkpoint import model_from_checkpoint, read_checkpoint, widened_to_depth

#: what must agree between the two checkpoints for a blend to be one network
SAME = ("model_name", "model_kwargs", "modality", "input_size")
#: training state that does not describe the blended weights
DROP = ("optimizer", "trainer", "rng")


def blend_state_dicts(base: dict[str, torch.Tensor], tuned: dict[str, torch.Tensor],
                      alpha: float) -> dict[str, torch.Tensor]:
    """``(1 - alpha) * base + alpha * tuned`` for floating tensors, ``tuned``'s for the others."""
    if not 0.0 <= alpha <= 1.0:
        raise CheckpointError(f"--alpha must be in [0, 1], got {alpha}")
    if base.keys() != tuned.keys():
        only = sorted(set(base) ^ set(tuned))[:3]
        raise CheckpointError(f"the two state dicts hold different tensors (e.g. {', '.join(only)})")
    out = {}
    for name, b in base.items():
        t = tuned[name]
        if b.shape != t.shape:
            raise CheckpointError(f"tensor {name} has shape {tuple(b.shape)} in base, {tuple(t.shape)} in tuned")
        out[name] = torch.lerp(b, t, alpha) if t.is_floating_point() else t.clone()
    return out


def blend_checkpoints(base_path: Path, tuned_path: Path, alpha: float) -> dict:
    """The checkpoint dict of the blend (the tuned checkpoint's records, blended weights)."""
    base, tuned = read_checkpoint(base_path), read_checkpoint(tuned_path)     # weights_only=True
    if base.get("modality") == "rgb" and tuned.get("modality") == "rgbd":
        base = _widened(base, tuned)
    for key in SAME:
        if base[key] != tuned[key]:
            raise CheckpointError(f"{base_path} and {tuned_path} differ in {key}: {base[key]!r} vs {tuned[key]!r}")
    out = {k: v for k, v in tuned.items() if k not in DROP}
    out["state_dict"] = blend_state_dicts(base["state_dict"], tuned["state_dict"], alpha)
    out["blend"] = {"base": str(base_path), "base_sha256": sha256_file(base_path), "tuned": str(tuned_path),
                    "tuned_sha256": sha256_file(tuned_path), "alpha": alpha}
    model_from_checkpoint(out, source="the blend")        # the blended weights load into the architecture
    return out


def _widened(rgb: dict, rgbd: dict) -> dict:
    """The rgb checkpoint as the rgbd model that ``train-model --init`` starts from it."""
    kwargs = {**rgb.get("model_kwargs", {}), "in_channels": rgbd.get("in_channels")}
    return {**rgb, "modality": "rgbd", "in_channels": rgbd.get("in_channels"), "model_kwargs": kwargs,
            "state_dict": widened_to_depth(rgb["state_dict"], rgbd["state_dict"])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", type=Path, required=True, help="the checkpoint the fine-tuning started from")
    ap.add_argument("--tuned", type=Path, required=True, help="the fine-tuned checkpoint")
    ap.add_argument("--alpha", type=float, required=True, help="0: base, 1: tuned")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    try:
        atomic_torch_save(blend_checkpoints(args.base, args.tuned, args.alpha), args.out)
    except QfaapError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: {1 - args.alpha:g} x {args.base} + {args.alpha:g} x {args.tuned}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
