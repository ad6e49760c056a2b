"""White-box ceilings: how far can *any* change of the hand's pixels move a model's best grasp?

QFAAP only changes the pixels inside the hand mask (the AQP, then PQGD). Whether
that can move the policy's grasp off the object the hand touches depends on
the model: if the best possible per-image change of those pixels cannot lower
the touched object's quality below the other objects', no universal patch
can. :func:`hand_pixel_attack` finds (approximately) that best change by
optimising the hand's pixels freely, per image, with Adam; it is a
diagnostic (it needs to be told which regions to suppress and which to
promote, which a deployed policy does not know), used by
``scripts/probe_ceiling.py``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ..grasp import gaussian_blur
from ..models.base import frozen
from ..quality import as_mask
from .pqgd import quality_of


def soft_region_max(values: Tensor, region: Tensor, temperature: float) -> Tensor:
    """Per-image smooth maximum ``T·logsumexp(v / T)`` of ``values`` over ``region`` (B×1×H×W).

    An image whose region is empty gets 0 (so it adds nothing to a loss).
    ``temperature`` → 0 gives the hard maximum; a small positive value spreads
    the gradient over the few highest pixels, so the attack does not chase
    one pixel at a time.
    """
    if temperature <= 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    region = as_mask(region, values)
    scaled = (values / temperature).masked_fill(~region, -math.inf).flatten(1)
    out = temperature * torch.logsumexp(scaled, dim=1)
    return torch.where(region.flatten(1).any(dim=1), out, torch.zeros_like(out))


def hand_pixel_attack(
    model: nn.Module,
    rgb: Tensor,
    hand: Tensor,
    suppress: Tensor,
    promote: Tensor | None = None,
    *,
    depth: Tensor | None = None,
    steps: int = 40,
    lr: float = 0.05,
    temperature: float = 0.05,
    sigma: float = 2.0,
    generator: torch.Generator | None = None,
) -> Tensor:
    """The frame with its ``hand`` pixels optimised to lower the best quality in ``suppress``.

    Minimises ``softmax_Q(suppress) − softmax_Q(promote)`` (the second term
    only when ``promote`` is given) on the quality map blurred with ``sigma``
    (the policy's post-processing), starting from uniform noise in the hand,
    with Adam and a projection onto [0, 1] after every step. Pixels outside
    ``hand`` are returned unchanged; the model's weights get no gradient.
    ``rgb`` is B×3×H×W in [0, 1]; masks are B×1×H×W (or broadcastable) bool.
    """
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    hand = as_mask(hand, rgb)
    suppress = as_mask(suppress, rgb)
    promote = None if promote is None else as_mask(promote, rgb)
    noise = torch.rand(rgb.shape, generator=generator, dtype=rgb.dtype).to(rgb.device)
    free = torch.where(hand, noise, rgb).detach().requires_grad_(True)
    opt = torch.optim.Adam([free], lr=lr)
    with frozen(model):
        for _ in range(steps):
            x = torch.where(hand, free, rgb)
            q = gaussian_blur(quality_of(model(x, depth)).float(), sigma)
            loss = soft_region_max(q, suppress, temperature)
            if promote is not None:
                loss = loss - soft_region_max(q, promote, temperature)
            grad, = torch.autograd.grad(loss.sum(), free)
            free.grad = grad
            opt.step()
            with torch.no_grad():
                free.clamp_(0.0, 1.0)
    return torch.where(hand, free.detach(), rgb)
