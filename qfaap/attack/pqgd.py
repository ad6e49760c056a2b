"""Projected Quality Gradient Descent (paper Eq. 11-13, SPEC §4).

Notebook use, with any model of the zoo::

    from qfaap.aqp import paste_in_mask
    from qfaap.pqgd import pqgd

    x1 = paste_in_mask(rgb, patch, hand_mask)         # x' = x(1-M) + p·M   (Eq. 11)
    x2 = pqgd(model, x1, hand_mask, depth, iters=5)   # N sign steps inside M (Eq. 13)
    maps = model(x2, depth)
    # the network passes in bf16 where the hardware has it (qfaap.runtime.precision); the step stays fp32
    x2 = pqgd(model, x1, hand_mask, depth, iters=5, precision="auto")

``rgb`` is B×3×H×W in [0, 1]; ``mask`` is H×W, B×H×W or B×1×H×W (bool, or
float > 0.5). The result is a new tensor; the inputs and the model are left
as they were.
"""

from __future__ import annotations

import math
from typing import Callable

import torch
from torch import Tensor, nn

from ..errors import AttackError, ConfigError
from ..quality import QUALITY_NORMS, as_mask, masked_mean, normalize_quality
from ..runtime.precision import network, resolve_precision

__all__ = ["pqgd", "quality_of"]


def quality_of(maps) -> Tensor:
    """The quality map of a model's output (a ``GraspMaps`` or any 4-tuple)."""
    q = getattr(maps, "quality", None)
    return q if q is not None else maps[0]


def _validate(model: nn.Module, rgb: Tensor, depth: Tensor | None, iters: int, step: float, eps: float,
              quality_norm: str) -> None:
    if not isinstance(model, nn.Module):
        raise AttackError(f"model must be a torch.nn.Module, got {type(model).__name__}")
    modality = getattr(model, "modality", "rgb")
    if modality == "depth":
        raise AttackError("PQGD perturbs RGB, but this model reads depth only (modality 'depth')")
    if modality == "rgbd" and depth is None:
        raise AttackError("this model reads RGB-D (modality 'rgbd'): pass depth=B×1×H×W")
    if not isinstance(rgb, Tensor) or rgb.dim() != 4 or rgb.shape[1] != 3:
        shape = tuple(rgb.shape) if isinstance(rgb, Tensor) else type(rgb).__name__
        raise AttackError(f"rgb must be a B×3×H×W tensor in [0, 1], got {shape}")
    if not rgb.is_floating_point():
        raise AttackError(f"rgb must be floating point in [0, 1], got dtype {rgb.dtype}")
    if depth is not None and (depth.dim() != 4 or depth.shape[1] != 1 or depth.shape[0] != rgb.shape[0]
                              or depth.shape[-2:] != rgb.shape[-2:]):
        raise AttackError(f"depth must be B×1×H×W matching rgb {tuple(rgb.shape)}, got {tuple(depth.shape)}")
    if isinstance(iters, bool) or not isinstance(iters, int) or iters < 0:
        raise AttackError(f"iters must be an integer >= 0, got {iters!r}")
    if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0):
        raise AttackError(f"step must be a finite number > 0, got {step!r}")
    if not (isinstance(eps, (int, float)) and math.isfinite(eps) and eps >= 0):
        raise AttackError(f"eps must be a finite number >= 0, got {eps!r}")
    if quality_norm not in QUALITY_NORMS:
        raise AttackError(f"quality_norm must be one of {', '.join(QUALITY_NORMS)}, got {quality_norm!r}")


def pqgd(
    model: nn.Module,
    rgb: Tensor,
    mask: Tensor,
    depth: Tensor | None = None,
    *,
    iters: int = 1,
    step: float = 0.008,
    eps: float = 8 / 255,
    quality_norm: str = "minmax",
    precision: str = "fp32",
    on_iter: Callable[[int, Tensor], None] | None = None,
) -> Tensor:
    """Raise the quality inside ``mask`` with ``iters`` projected sign-gradient steps.

    ``rgb`` is the patched frame x' (B×3×H×W in [0, 1]). Each iteration takes
    L = −mean(Q inside M) per image (Q min–max normalised per image unless
    ``quality_norm="none"``), steps x'' ← x'' − step·sign(∂L/∂x'') and projects
    onto the ε-ball around x' and onto [0, 1]; pixels outside the mask stay
    equal to x' exactly. Only the input gets a gradient (``autograd.grad`` on
    it, with the model's parameters frozen and their ``requires_grad`` flags
    restored afterwards), so no ``.grad`` is written. The model runs in eval
    mode for the attack and is put back in its previous mode. Depth, when the
    model uses it, passes through unchanged. An empty mask (or ``iters=0``)
    returns a copy of ``rgb``. Where the gradient is NaN (a non-finite quality
    map) the pixel does not move, so the result stays in the ε-ball and [0, 1].

    ``precision`` (``fp32``, ``bf16`` or ``auto``, see :mod:`qfaap.runtime.precision`)
    sets the autocast of the network passes only; the loss, its normalisation
    and the step are fp32, and the sign step makes the result insensitive to
    the network's rounding.

    ``on_iter(k, x_k)``, when given, is called after each iteration k = 1 … ``iters`` with
    that iterate (later iterations never modify it). Iteration k does not depend on how many
    follow, so one run with ``iters=9`` and ``on_iter`` yields the results of N = 1 … 9 at the
    cost of nine iterations (:func:`qfaap.attack.scoring.score_methods` scores several N this way).
    """
    _validate(model, rgb, depth, iters, step, eps, quality_norm)
    try:
        precision = resolve_precision(precision, rgb.device)
    except ConfigError as exc:
        raise AttackError(str(exc)) from None
    m = as_mask(mask, rgb)
    x0 = rgb.detach()
    if iters == 0 or not bool(m.any()):
        return x0.clone()
    from ..models.base import frozen

    depth = depth.detach() if depth is not None else None
    x = x0.clone()
    with frozen(model, eval_mode=True), torch.enable_grad():
        for k in range(1, iters + 1):
            x = x.detach().requires_grad_(True)   # a view: the iterate handed to on_iter keeps no grad flag
            q = normalize_quality(quality_of(network(model, x, depth, precision=precision)), quality_norm)
            # Per-image means summed, so each sample's step is its own (batched == per sample).
            loss = -masked_mean(q, m).sum()
            (grad,) = torch.autograd.grad(loss, x)
            with torch.no_grad():
                # a NaN gradient (a broken model output) leaves its pixel where it is
                cand = x - step * torch.nan_to_num(grad.sign(), nan=0.0)
                cand = torch.minimum(torch.maximum(cand, x0 - eps), x0 + eps).clamp_(0.0, 1.0)
                x = torch.where(m, cand, x0)
            if on_iter is not None:
                on_iter(k, x)
    return x.detach()
