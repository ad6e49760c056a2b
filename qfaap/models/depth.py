"""What a network sees of the depth: the kinds of depth input, and the table fitted from the depth itself.

Sources store depth of different kinds. A Cornell TIFF holds each point's distance from the point cloud's
origin (the robot base: a steep, curved field of 0.8-1.5 m across one crop), a render or a RealSense frame the
camera's z over a table seen at any angle. ``"distance"`` feeds the stored depth minus its mean, as the reference
does, so a network trained on one kind meets another kind as a different input. ``"height"`` is one
representation for all of them: how far each pixel lies in front of the table surface, fitted to the depth
of the crop itself (no intrinsics, no point cloud needed), so the table reads 0 and an object its height.

The surface is the inverse of a quadratic in image coordinates: the best of a set of planes, refined by least
squares that drop, step by step, the pixels lying well in front of it (objects, hands). It holds a plane seen
at any angle exactly (a plane's inverse depth is affine in the pixel coordinates) and follows Cornell's
curved distance field; on the development Cornell crops pcd0100-pcd0149 it puts a median 95 % of
the pixels, objects included, within 5 mm of the table. What "height" measures is the depth difference
along the source's own depth axis: true height for a top-down camera, up to 1 / cos(tilt) more for an
oblique one, and a compressed height for Cornell's distance-from-base field.
"""

from __future__ import annotations

import torch
from torch import Tensor

#: the depth inputs a model may be trained on (a checkpoint without the key is "distance", as before)
DEPTH_KINDS = ("distance", "height")
#: a pixel belongs to a plane hypothesis within this distance of it (metres)
_PLANE_BAND_M = 0.008
#: the refits of the quadratic: each keeps the pixels within this distance of the last surface (metres)
_REFIT_BANDS_M = (0.008, 0.008, 0.006, 0.005)
#: heights are clipped to this range (metres): below the table is noise or a hole, above it reach the gripper
HEIGHT_RANGE_M = (-0.05, 0.5)


def check_depth_kind(kind: str, where: str = "depth_kind") -> str:
    """``kind`` if it is one of :data:`DEPTH_KINDS`, else a ValueError naming it."""
    if kind not in DEPTH_KINDS:
        raise ValueError(f"{where} {kind!r} is not a depth kind; use one of {', '.join(DEPTH_KINDS)}")
    return kind


def _quadratic_basis(height: int, width: int, stride: int, device: torch.device) -> Tensor:
    """``(N, 6)`` rows ``1, u, v, u^2, uv, v^2`` over every ``stride``-th pixel, coordinates in [-0.5, 0.5]."""
    v, u = torch.meshgrid(torch.arange(0, height, stride, device=device, dtype=torch.float64),
                          torch.arange(0, width, stride, device=device, dtype=torch.float64), indexing="ij")
    u = u.reshape(-1) / max(width - 1, 1) - 0.5
    v = v.reshape(-1) / max(height - 1, 1) - 0.5
    return torch.stack([torch.ones_like(u), u, v, u * u, u * v, v * v], dim=1)


@torch.no_grad()
def fit_table_surface(depth: Tensor, *, stride: int = 4, hypotheses: int = 96) -> Tensor:
    """The table surface under each ``B x 1 x H x W`` depth image, fitted to the depth (same shape, metres).

    The fit works on the inverse depth, in which a plane seen by a pinhole camera is exactly affine in the
    pixel coordinates (an oblique camera's z is not polynomial). On every ``stride``-th pixel: planes through
    ``hypotheses`` fixed random triples of pixels are scored by the pixels within 8 mm of them less twice
    those more than 20 mm behind them (nothing lies under a table; a box's top has the table under it); the
    best plane's pixels then seed a quadratic, refitted to the pixels within 8, 8, 6 and 5 mm of it, so
    objects and hands stay out of the fit and the table's curvature (Cornell's field) is followed.
    """
    b, _, h, w = depth.shape
    basis = _quadratic_basis(h, w, stride, depth.device)                   # N x 6
    z = depth[:, 0, ::stride, ::stride].reshape(b, -1).to(torch.float64).clamp_min(1e-3)  # B x N
    keep = _best_plane_pixels(z, basis[:, :3], hypotheses)
    coef = _weighted_fit(z, basis, keep)
    for band in _REFIT_BANDS_M:
        # a band on both sides: the table's pixels join as the surface bends to them, an object's never
        # (a one-sided trim lets a surface that slid behind the table drop the table and run away)
        coef = _weighted_fit(z, basis, (_in_front(z, coef, basis).abs() < band).to(torch.float64))
    full = _quadratic_basis(h, w, 1, depth.device)
    return (1.0 / (coef @ full.T).clamp_min(1e-3)).reshape(b, 1, h, w).to(depth.dtype)


def _in_front(z: Tensor, coef: Tensor, basis: Tensor) -> Tensor:
    """How far each pixel lies in front of the surface ``1 / (basis @ coef)`` (metres; behind it: negative)."""
    return 1.0 / torch.einsum("...i,ni->...n", coef, basis).clamp_min(1e-3) - z


def _best_plane_pixels(z: Tensor, plane_basis: Tensor, hypotheses: int) -> Tensor:
    """``B x N`` 0/1: the pixels within 8 mm of each image's best plane of the fixed random triples."""
    n = z.shape[1]
    triples = torch.randint(0, n, (hypotheses, 3), generator=torch.Generator().manual_seed(0)).to(z.device)
    a = plane_basis[triples]                                               # K x 3 x 3
    coef, _ = torch.linalg.solve_ex(a.expand(z.shape[0], -1, -1, -1), (1.0 / z)[:, triples])  # B x K x 3
    front = _in_front(z[:, None, :], coef, plane_basis)                    # B x K x N
    score = (front.abs() < _PLANE_BAND_M).sum(-1) - 2 * (front < -0.020).sum(-1)
    score = torch.where(torch.isfinite(front).all(-1), score, torch.full_like(score, -n * 3))
    best = score.argmax(dim=1)
    return (front[torch.arange(z.shape[0]), best].abs() < _PLANE_BAND_M).to(torch.float64)


def _weighted_fit(z: Tensor, basis: Tensor, keep: Tensor) -> Tensor:
    """Coefficients (B x terms) of ``1/z ~ basis @ c`` over the kept pixels, by depth residuals."""
    weight = keep * z ** 4      # d(1/z) = -dz / z^2: weights z^4 turn its squares into dz^2
    ridge = 1e-12 * torch.eye(basis.shape[1], dtype=torch.float64, device=z.device)
    # weighted normal equations, batched, with a ridge for an image whose pixels all left the fit
    gram = torch.einsum("bn,ni,nj->bij", weight, basis, basis) + ridge
    rhs = torch.einsum("bn,ni,bn->bi", weight, basis, 1.0 / z)
    return torch.linalg.solve(gram, rhs)


def table_height(depth: Tensor) -> Tensor:
    """Height in front of the fitted table surface (metres, table 0, up positive), clipped to HEIGHT_RANGE_M.

    Differentiable in ``depth`` (the surface is fitted without gradient), so attacks on depth still work.
    """
    return (fit_table_surface(depth) - depth).clamp(*HEIGHT_RANGE_M)


def depth_input(depth: Tensor, kind: str) -> Tensor:
    """The network's depth channel of ``kind`` from depth in metres (``B x 1 x H x W``)."""
    if kind == "height":
        return table_height(depth)
    if kind == "distance":
        # the reference normalisation: clip(depth - per-image mean, -1, 1)
        return (depth - depth.mean(dim=(1, 2, 3), keepdim=True)).clamp(-1.0, 1.0)
    raise ValueError(f"unknown depth kind {kind!r}; use one of {', '.join(DEPTH_KINDS)}")
