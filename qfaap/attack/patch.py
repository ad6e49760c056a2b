"""The Adversarial Quality Patch as an image: placing it, pasting it, and its files (paper Eq. 5, 11; SPEC §3).

Everything works in pixel space: images are B×3×H×W RGB in [0, 1], the patch
is 3×S×S in [0, 1], masks are boolean B×1×H×W. Nothing here loops over the
samples of a batch.

Placement is split into *drawing* (:func:`sample_placements`, a table of
fractions from a generator, independent of image and patch size) and *applying*
(:func:`apply_patch`), so that an evaluation can draw one fixed table for its
whole test set and get the same placements whatever the batch size.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from ..errors import AttackError
from ..quality import as_mask


# --------------------------------------------------------------------------- placement


class Placement(NamedTuple):
    """Random patch placements as fractions, one row per sample.

    ``scale`` is the side of the pasted patch as a fraction of the patch's own
    side; ``fy``/``fx`` in [0, 1) pick the top-left corner among the positions
    that keep the patch fully inside the image.
    """

    scale: Tensor
    fy: Tensor
    fx: Tensor

    @property
    def rows(self) -> int:
        """Number of placements (``len()`` stays the tuple's field count)."""
        return int(self.scale.shape[0])

    def select(self, index: Tensor | slice) -> "Placement":
        """Rows ``index`` of the table (e.g. the samples of one batch)."""
        return Placement(self.scale[index], self.fy[index], self.fx[index])

    def to(self, device: torch.device | str) -> "Placement":
        return Placement(self.scale.to(device), self.fy.to(device), self.fx.to(device))

def sample_placements(
    n: int,
    *,
    scale_range: tuple[float, float] = (0.1, 1.0),
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> Placement:
    """Draw ``n`` placements: scale uniform in ``scale_range``, positions uniform."""
    lo, hi = scale_range
    if not (0.0 < lo <= hi):
        raise AttackError(f"scale_range must satisfy 0 < low <= high, got {scale_range}")
    if n < 0:
        raise AttackError(f"number of placements must be >= 0, got {n}")
    gen_device = generator.device if generator is not None else torch.device("cpu")
    u = torch.rand(3, n, generator=generator, device=gen_device)
    u = u.to(device) if device is not None else u
    return Placement(lo + (hi - lo) * u[0], u[1], u[2])

def placement_boxes(placement: Placement, patch_side: int, height: int, width: int) -> tuple[Tensor, Tensor, Tensor]:
    """Integer (top, left, side) of each pasted square, fully inside an H×W image."""
    side = torch.round(placement.scale * patch_side).long().clamp(1, min(height, width))
    # floor(f · (number of valid positions)) with f < 1 keeps the upper bound inclusive.
    top = torch.floor(placement.fy * (height - side + 1).to(placement.fy.dtype)).long()
    left = torch.floor(placement.fx * (width - side + 1).to(placement.fx.dtype)).long()
    top = torch.minimum(top, height - side)
    left = torch.minimum(left, width - side)
    return top, left, side

def box_masks(top: Tensor, left: Tensor, side: Tensor, height: int, width: int) -> Tensor:
    """Boolean B×1×H×W masks of the squares [top, top+side) × [left, left+side)."""
    rows = torch.arange(height, device=top.device).view(1, height, 1)
    cols = torch.arange(width, device=top.device).view(1, 1, width)
    t, l, s = top.view(-1, 1, 1), left.view(-1, 1, 1), side.view(-1, 1, 1)
    inside = (rows >= t) & (rows < t + s) & (cols >= l) & (cols < l + s)
    return inside.unsqueeze(1)

def _check_images_patch(images: Tensor, patch: Tensor) -> None:
    if images.dim() != 4 or images.shape[1] != 3:
        raise AttackError(f"images must be B×3×H×W RGB, got shape {tuple(images.shape)}")
    if patch.dim() != 3 or patch.shape[0] != 3 or patch.shape[1] != patch.shape[2]:
        raise AttackError(f"patch must be 3×S×S, got shape {tuple(patch.shape)}")

def apply_patch(images: Tensor, patch: Tensor, placement: Placement) -> tuple[Tensor, Tensor]:
    """Paste ``patch`` into each image, scaled (bilinear) and placed per ``placement``.

    Returns ``(patched, mask)``: the patched RGB (B×3×H×W) and the boolean masks
    of the pasted squares (B×1×H×W). Pixels outside a mask are the input's,
    bit for bit. Differentiable with respect to ``patch`` (and ``images``).

    The whole batch is resampled with one ``affine_grid``/``grid_sample``: for
    a square of side s at (top, left), the output pixel centre x + ½ maps to
    the patch coordinate (x + ½ − left)·S/s, which is exactly what
    ``F.interpolate(patch, size=s, mode="bilinear", align_corners=False)``
    samples.
    """
    _check_images_patch(images, patch)
    b, _, h, w = images.shape
    if placement.rows != b:
        raise AttackError(f"placement has {placement.rows} rows for a batch of {b}")
    placement = placement.to(images.device)
    top, left, side = placement_boxes(placement, patch.shape[-1], h, w)
    s = side.to(images.dtype)
    zeros = torch.zeros_like(s)
    theta = torch.stack(
        [
            torch.stack([w / s, zeros, (w - 2 * left.to(images.dtype)) / s - 1], dim=1),
            torch.stack([zeros, h / s, (h - 2 * top.to(images.dtype)) / s - 1], dim=1),
        ],
        dim=1,
    )
    grid = F.affine_grid(theta, [b, 3, h, w], align_corners=False)
    warped = F.grid_sample(patch.to(images.dtype).unsqueeze(0).expand(b, -1, -1, -1), grid,
                           mode="bilinear", padding_mode="border", align_corners=False)
    mask = box_masks(top, left, side, h, w)
    return torch.where(mask, warped, images), mask

def resize_patch(patch: Tensor, height: int, width: int) -> Tensor:
    """The patch resized (bilinear) to a full H×W frame: 1×3×H×W (SPEC §4's p_full)."""
    if patch.dim() != 3 or patch.shape[0] != 3:
        raise AttackError(f"patch must be 3×S×S, got shape {tuple(patch.shape)}")
    p = patch.unsqueeze(0)
    if tuple(p.shape[-2:]) == (height, width):
        return p
    return F.interpolate(p, size=(height, width), mode="bilinear", align_corners=False)

def paste_in_mask(images: Tensor, patch: Tensor, mask: Tensor) -> Tensor:
    """x' = x·(1 − M) + p_full·M (Eq. 11) for arbitrary (e.g. hand-shaped) masks."""
    _check_images_patch(images, patch)
    m = as_mask(mask, images)
    full = resize_patch(patch.to(images.dtype), images.shape[-2], images.shape[-1])
    return torch.where(m, full, images)

def init_patch(side: int, *, generator: torch.Generator | None = None,
               device: torch.device | str | None = None) -> Tensor:
    """A fresh 3×S×S patch drawn from U(0, 1) (SPEC §3)."""
    if side < 1:
        raise AttackError(f"patch side must be >= 1, got {side}")
    gen_device = generator.device if generator is not None else torch.device("cpu")
    p = torch.rand(3, side, side, generator=generator, device=gen_device)
    return p.to(device) if device is not None else p


# --------------------------------------------------------------------------- files

PATCH_FORMAT = "qfaap-aqp/1"

def patch_to_uint8(patch: Tensor):
    """3×S×S in [0, 1] → S×S×3 uint8 RGB (what the PNG stores)."""
    return (patch.detach().clamp(0, 1) * 255).round().to(torch.uint8).permute(1, 2, 0).cpu().numpy()

def save_patch(stem, patch: Tensor, **meta) -> tuple:
    """Write ``stem.png`` (lossless 8-bit RGB) and ``stem.pt`` (float tensor + ``meta``), atomically."""
    from pathlib import Path

    from ..fileio import atomic_imwrite, atomic_torch_save

    stem = Path(stem)
    png = atomic_imwrite(stem.with_suffix(".png"), patch_to_uint8(patch), rgb=True)
    pt = atomic_torch_save({"format": PATCH_FORMAT, "patch": patch.detach().float().cpu().clone(), **meta},
                           stem.with_suffix(".pt"))
    return png, pt

def _image_to_patch(img, path) -> Tensor:
    """A decoded PNG/JPEG (OpenCV order) as 3×H×W RGB in [0, 1]; gray, alpha and 16-bit converted with a warning."""
    import warnings

    import numpy as np

    notes = []
    if img.dtype == np.uint16:
        img = img.astype(np.float32) / 65535.0
        notes.append("16-bit scaled to [0, 1]")
    elif img.dtype == np.uint8:
        img = img.astype(np.float32) / 255.0
    else:
        raise AttackError(f"{path}: unsupported patch image dtype {img.dtype} (use 8-bit RGB)")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
        notes.append("grayscale replicated to RGB")
    elif img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]  # the alpha channel carries no meaning for a patch: dropped, not composited
        notes.append("alpha channel dropped")
    elif not (img.ndim == 3 and img.shape[2] == 3):
        raise AttackError(f"{path}: a patch image must be gray, RGB or RGBA, got shape {img.shape}")
    if notes:
        warnings.warn(f"{path}: {', '.join(notes)} (a patch is 8-bit RGB)", UserWarning, stacklevel=3)
    rgb = img[:, :, ::-1].copy()  # OpenCV stores BGR(A)
    return torch.from_numpy(rgb).permute(2, 0, 1).contiguous()

def load_patch(path, device: torch.device | str | None = None, *, size: int | None = None) -> Tensor:
    """Read a patch from an image (PNG/JPEG) or a ``save_patch`` ``.pt`` file: 3×S×S in [0, 1].

    Conversions, each with a ``UserWarning`` naming the file (the CLI shows it
    on stderr): a grayscale image is replicated to RGB, an alpha channel is
    dropped, a 16-bit image is scaled to [0, 1], and with ``size`` a patch of
    another side (or a non-square one) is resized (bilinear) to ``size``×``size``.
    Anything else that is not a patch raises :class:`AttackError`.
    """
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise AttackError(f"patch file not found: {path}")
    if path.suffix == ".pt":
        try:
            obj = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # truncated or foreign file; torch's own message runs to several lines
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
            raise AttackError(f"cannot read patch tensor {path}: {first}") from None
        patch = obj.get("patch") if isinstance(obj, dict) else obj
        if not isinstance(patch, Tensor):
            raise AttackError(f"{path} holds no patch tensor")
        if patch.dim() != 3 or patch.shape[0] != 3:
            raise AttackError(f"{path}: a patch tensor must be 3×S×S RGB, got shape {tuple(patch.shape)}")
    else:
        import cv2

        try:
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        except cv2.error:   # OpenCV refuses some headers by raising (an image past its size limits)
            img = None
        if img is None:
            raise AttackError(f"cannot read patch image {path}")
        patch = _image_to_patch(img, path)
    return check_patch(patch, device, size=size, name=str(path), stacklevel=3)

def check_patch(patch: Tensor, device: torch.device | str | None = None, *, size: int | None = None,
                name: str = "patch", stacklevel: int = 2) -> Tensor:
    """A patch tensor made ready for use: 3×S×S float in [0, 1] on ``device`` (a new tensor, detached).

    What :func:`load_patch` does after reading a file, for a patch already in
    memory (e.g. :attr:`qfaap.aqp.AQPResult.patch`): with ``size`` a patch of
    another side is resized (bilinear, with a ``UserWarning``); a tensor that is
    not 3×H×W, not square (without ``size``) or not finite raises
    :class:`AttackError` naming ``name``.
    """
    import warnings

    if not isinstance(patch, Tensor) or patch.dim() != 3 or patch.shape[0] != 3:
        shape = tuple(patch.shape) if isinstance(patch, Tensor) else type(patch).__name__
        raise AttackError(f"{name}: a patch tensor must be 3×S×S RGB, got {shape}")
    patch = patch.detach().float().cpu()
    if not bool(torch.isfinite(patch).all()):
        raise AttackError(f"{name}: the patch holds non-finite values")
    h, w = patch.shape[1:]
    if size is not None and (h, w) != (size, size):
        warnings.warn(f"{name}: patch {h}×{w} resized to {size}×{size} (bilinear)", UserWarning,
                      stacklevel=stacklevel)
        patch = F.interpolate(patch.unsqueeze(0), size=(size, size), mode="bilinear", align_corners=False)[0]
    elif h != w:
        raise AttackError(f"{name}: a patch must be square, got {h}×{w}")
    elif h == 0:
        raise AttackError(f"{name}: the patch is empty (0×0)")
    patch = patch.clamp(0, 1)
    return patch.to(device) if device is not None else patch
