"""The AQP objective (paper Eq. 5-8, SPEC §3, §5, §13): the quality terms, total variation and the ring term.

Computed on the frozen model's quality map; region statistics come from
:mod:`qfaap.quality` (over the region's pixels, never a map times a 0/1 mask).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import torch
from torch import Tensor

from ..errors import AttackError
from ..quality import as_mask, masked_max, masked_mean, masked_min, masked_var, normalize_quality, ring_masks

LossVariant = Literal["paper", "reference"]
LOSS_VARIANTS = ("paper", "reference")


def total_variation(patch: Tensor, variant: str = "paper") -> Tensor:
    """TV of a C×H×W patch.

    ``paper``: mean |horizontal neighbour difference| + mean |vertical
    neighbour difference| (≈ 2/3 for a U(0,1) patch). ``reference``: the
    authors' form (after Thys et al.): sums of |difference + 1e-6| over both
    directions divided by the number of patch elements.
    """
    dh = patch[..., :, 1:] - patch[..., :, :-1]
    dv = patch[..., 1:, :] - patch[..., :-1, :]
    if variant == "reference":
        return ((dh + 1e-6).abs().sum() + (dv + 1e-6).abs().sum()) / patch.numel()
    return dh.abs().mean() + dv.abs().mean()

class AQPLoss(NamedTuple):
    """The AQP objective and its pieces (all scalars; ``total`` is what is minimised)."""

    total: Tensor
    quality: Tensor  # L_q^p (Eq. 5)
    tv: Tensor       # L_tv (Eq. 6), unweighted
    diff: Tensor     # L_d (Eq. 7), unweighted
    ring: Tensor     # neighbourhood term, unweighted (0 when off)
    mean_in: Tensor  # mean over images of E(Q inside the mask), on the normalised map

def aqp_loss(
    quality: Tensor,
    mask: Tensor,
    patch: Tensor,
    *,
    variant: str = "paper",
    quality_norm: str = "minmax",
    alpha: float = 0.1,
    beta: float = 0.1,
    gamma: float = 0.5,
    ring_weight: float = 0.0,
    ring_px: int = 8,
) -> AQPLoss:
    """L = L_q^p + β·L_tv + γ·L_d (+ λ·ring), on the quality map ``quality`` (B×1×H×W).

    ``paper`` (default): mean, variance and minimum over the mask's pixels,
    maximum over the pixels outside it, α, β, γ as given, plain TV.
    ``reference`` reproduces the authors' code: mean and (detached) variance
    of the zero-masked full map, minimum over the zero-masked map (so 0 and
    L_d pushes the outside maximum down), 0.1·L_d and 0.5·max(TV, 0.1); α, β,
    γ are ignored there.

    The ring term (off unless ``ring_weight`` > 0) is the mean over images of
    the maximum quality in the ``ring_px`` band around the mask, normalised
    with the image's min and max held constant (SPEC §13).
    """
    if variant not in LOSS_VARIANTS:
        raise AttackError(f"variant must be one of {', '.join(LOSS_VARIANTS)}, got {variant!r}")
    if quality.dim() != 4 or quality.shape[1] != 1:
        raise AttackError(f"quality must be B×1×H×W, got shape {tuple(quality.shape)}")
    if ring_weight < 0:
        raise AttackError(f"ring_weight must be >= 0, got {ring_weight}")
    m = as_mask(mask, quality)
    q = normalize_quality(quality, quality_norm)
    outside = ~m
    zero = quality.new_zeros(())

    # Images whose mask is empty (a hand outside the frame) carry no patch term.
    valid = m.any(dim=(-3, -2, -1))
    n_valid = valid.sum().clamp(min=1).to(q.dtype)

    def mean_valid(per_image: Tensor) -> Tensor:
        return torch.where(valid, per_image, zero).sum() / n_valid

    if variant == "paper":
        mean_in = masked_mean(q, m)
        var_in = masked_var(q, m)
        l_q = mean_valid(-mean_in + alpha * var_in)
        min_in = torch.where(valid, masked_min(q, m), zero)
        has_out = outside.any(dim=(-3, -2, -1))
        # A patch covering the whole image has no outside: its L_d is 0, not inf.
        max_out = torch.where(has_out, masked_max(q, outside), min_in)
        l_d = mean_valid((min_in - max_out).abs())
        tv = total_variation(patch, "paper")
        total = l_q + beta * tv + gamma * l_d
    else:
        zq = torch.where(m, q, zero)
        mean_in = masked_mean(q, m)
        var_full = zq.flatten(1).var(dim=1).mean().detach()
        l_q = -zq.mean() + 0.1 * var_full
        min_masked = zq.amin(dim=(-3, -2, -1))
        max_out = torch.where(outside, q, zero).amax(dim=(-3, -2, -1))
        l_d = (min_masked - max_out).abs().mean()
        tv = total_variation(patch, "reference")
        total = l_q + 0.1 * l_d + 0.5 * torch.clamp(tv, min=0.1)

    ring = zero
    if ring_weight > 0:
        band = ring_masks(m, ring_px)
        qr = normalize_quality(quality, quality_norm, detach_range=True)
        has_band = band.any(dim=(-3, -2, -1))
        ring = torch.where(has_band, masked_max(qr, band), zero).sum() / has_band.sum().clamp(min=1).to(q.dtype)
        total = total + ring_weight * ring
    return AQPLoss(total, l_q, tv, l_d, ring, mean_valid(mean_in))
