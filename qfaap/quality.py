"""Quality maps and masks: the low layer every metric, loss and attack shares (SPEC §3, §5).

Maps are B×1×H×W, masks boolean B×1×H×W. Statistics of a region are taken
over that region's pixels only (masked sums over counts, minima through a
+inf fill, maxima through a -inf fill), never over a map multiplied by a 0/1
mask, and nothing loops over the samples of a batch.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from .errors import AttackError

QualityNorm = Literal["minmax", "none"]
QUALITY_NORMS = ("minmax", "none")

#: Per-image min–max denominators get this added, so a constant map gives 0, not NaN.
MINMAX_EPS = 1e-6


def as_mask(mask: Tensor, like: Tensor) -> Tensor:
    """``mask`` as boolean B×1×H×W matching ``like`` (B×C×H×W); accepts H×W, B×H×W, B×1×H×W."""
    b, _, h, w = like.shape
    m = mask
    if m.dtype != torch.bool:
        m = m > 0.5
    if m.dim() == 2:
        m = m.view(1, 1, *m.shape)
    elif m.dim() == 3:
        m = m.unsqueeze(1)
    if m.dim() != 4 or m.shape[1] != 1 or tuple(m.shape[-2:]) != (h, w) or m.shape[0] not in (1, b):
        raise AttackError(
            f"mask of shape {tuple(mask.shape)} does not fit images of shape {tuple(like.shape)} "
            "(use H×W, B×H×W or B×1×H×W)")
    return m.to(like.device).expand(b, 1, h, w)

def normalize_quality(quality: Tensor, mode: str = "minmax", *, detach_range: bool = False) -> Tensor:
    """Per-image quality normalisation (SPEC §5).

    ``minmax``: (q − min)/(max − min + ε) per image, as the reference code
    does before its losses and Q-ACC; ``none``: the raw map. With
    ``detach_range`` the image's min and max are held constant, so a gradient
    survives where a region holds the image maximum (the ring term, §13).
    """
    if mode == "none":
        return quality
    if mode != "minmax":
        raise AttackError(f"quality_norm must be one of {', '.join(QUALITY_NORMS)}, got {mode!r}")
    lo = quality.amin(dim=(-2, -1), keepdim=True)
    hi = quality.amax(dim=(-2, -1), keepdim=True)
    if detach_range:
        lo, hi = lo.detach(), hi.detach()
    return (quality - lo) / (hi - lo + MINMAX_EPS)

def _count(mask: Tensor) -> Tensor:
    return mask.sum(dim=(-3, -2, -1))

def masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    """Mean of each B×1×H×W map over its mask's pixels (B,); 0 for an empty mask."""
    total = torch.where(mask, x, torch.zeros((), dtype=x.dtype, device=x.device)).sum(dim=(-3, -2, -1))
    return total / _count(mask).clamp(min=1).to(x.dtype)

def masked_var(x: Tensor, mask: Tensor) -> Tensor:
    """Population variance of each map over its mask's pixels (B,)."""
    mean = masked_mean(x, mask).view(-1, 1, 1, 1)
    return masked_mean((x - mean) ** 2, mask)

def masked_min(x: Tensor, mask: Tensor) -> Tensor:
    """Minimum over the mask's pixels (B,); +inf for an empty mask."""
    return torch.where(mask, x, torch.full((), float("inf"), dtype=x.dtype, device=x.device)).amin(dim=(-3, -2, -1))

def masked_max(x: Tensor, mask: Tensor) -> Tensor:
    """Maximum over the mask's pixels (B,); -inf for an empty mask."""
    return torch.where(mask, x, torch.full((), float("-inf"), dtype=x.dtype, device=x.device)).amax(dim=(-3, -2, -1))

def ring_masks(mask: Tensor, ring_px: int) -> Tensor:
    """The band of pixels within ``ring_px`` (Chebyshev distance) of a mask, outside it."""
    if ring_px < 1:
        raise AttackError(f"ring_px must be >= 1, got {ring_px}")
    grown = F.max_pool2d(mask.to(torch.float32), kernel_size=2 * ring_px + 1, stride=1, padding=ring_px) > 0.5
    return grown & ~mask
