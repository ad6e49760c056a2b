"""Planar grasp rectangles, the four label maps, and decoding network maps to grasps.

Conventions used everywhere in qfaap:

* A batch of rectangles is a float array of shape ``(N, 5)`` with columns
  ``[x, y, angle, opening, jaw]``: ``x`` = column and ``y`` = row in pixels,
  ``angle`` in radians, counter-clockwise-positive *on screen* (image y points
  down, so the opening axis direction in (x, y) is ``(cos a, -sin a)``), folded
  into ``[-pi/2, pi/2)``; ``opening`` is the length along the gripper-closing
  axis (``|p0 p1|`` in Cornell files) and ``jaw`` the plate size (``|p1 p2|``).
* Corners are ``(N, 4, 2)`` in (x, y); ``p0 -> p1`` is the opening axis and
  ``p1 -> p2`` a jaw, as in Cornell, OCID and GG-CNN.
* Label maps are ``(4, H, W)``: quality (1 on the central third of each
  rectangle along its opening axis), ``cos 2a``, ``sin 2a``, and
  ``opening / width_scale`` clipped to [0, 1], where ``width_scale = S / 2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

RECT_COLUMNS = ("x", "y", "angle", "opening", "jaw")


def fold_angle(angle):
    """Fold angles (radians) into ``[-pi/2, pi/2)``: a grasp is symmetric under 180 degrees."""
    return (np.asarray(angle) + np.pi / 2) % np.pi - np.pi / 2


def as_rects(rects) -> np.ndarray:
    """Validate and return an ``(N, 5)`` float64 rectangle array (empty input gives ``(0, 5)``)."""
    arr = np.asarray(rects, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 5))
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] < 5:
        raise ValueError(f"grasp rectangles must have shape (N, 5) [x, y, angle, opening, jaw], got {arr.shape}")
    return arr[:, :5]


@dataclass(frozen=True)
class GraspRect:
    """One grasp rectangle (see the module docstring for the conventions)."""

    x: float
    y: float
    angle: float
    opening: float
    jaw: float

    def to_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.angle, self.opening, self.jaw], dtype=np.float64)

    @classmethod
    def from_array(cls, row) -> "GraspRect":
        return cls(*map(float, np.asarray(row)[:5]))

    def corners(self) -> np.ndarray:
        """The 4 corners (x, y), shape ``(4, 2)``."""
        return rects_to_corners(self.to_array()[None])[0]

    @classmethod
    def from_corners(cls, corners) -> "GraspRect":
        return cls.from_array(rects_from_corners(np.asarray(corners)[None])[0])

    @property
    def angle_deg(self) -> float:
        return math.degrees(self.angle)


def rects_from_corners(corners) -> np.ndarray:
    """``(N, 4, 2)`` corners (x, y) with ``p0 -> p1`` the opening axis -> ``(N, 5)`` rectangles."""
    c = np.asarray(corners, dtype=np.float64)
    if c.size == 0:
        return np.zeros((0, 5))
    if c.ndim != 3 or c.shape[1:] != (4, 2):
        raise ValueError(f"corners must have shape (N, 4, 2), got {c.shape}")
    d01 = c[:, 1] - c[:, 0]
    d12 = c[:, 2] - c[:, 1]
    angle = fold_angle(np.arctan2(-d01[:, 1], d01[:, 0]))
    centre = c.mean(axis=1)
    return np.stack(
        [centre[:, 0], centre[:, 1], angle, np.hypot(*d01.T), np.hypot(*d12.T)], axis=1
    )


def _axes(angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit opening axis ``u`` and jaw axis ``v`` in (x, y) for on-screen CCW angles."""
    u = np.stack([np.cos(angle), -np.sin(angle)], axis=-1)
    v = np.stack([np.sin(angle), np.cos(angle)], axis=-1)
    return u, v


def rects_to_corners(rects) -> np.ndarray:
    """``(N, 5)`` rectangles -> ``(N, 4, 2)`` corners (x, y); ``p0 -> p1`` along the opening axis."""
    r = as_rects(rects)
    u, v = _axes(r[:, 2])
    c = r[:, None, :2]
    hu = (r[:, 3] / 2)[:, None, None] * u[:, None, :]
    hv = (r[:, 4] / 2)[:, None, None] * v[:, None, :]
    signs_u = np.array([-1.0, 1.0, 1.0, -1.0])[None, :, None]
    signs_v = np.array([-1.0, -1.0, 1.0, 1.0])[None, :, None]
    return c + signs_u * hu + signs_v * hv


# --------------------------------------------------------------------------- transforms


def offset_rects(rects, dx: float, dy: float) -> np.ndarray:
    """Shift rectangles by ``(dx, dy)`` pixels (e.g. ``-left, -top`` for a crop)."""
    r = as_rects(rects).copy()
    r[:, 0] += dx
    r[:, 1] += dy
    return r


def scale_rects(rects, factor: float) -> np.ndarray:
    """Scale positions and sizes about the origin (an image resize by ``factor``)."""
    r = as_rects(rects).copy()
    r[:, [0, 1, 3, 4]] *= factor
    return r


def rotate_rects(rects, angle: float, center: tuple[float, float]) -> np.ndarray:
    """Rotate rectangles by ``angle`` (radians, CCW on screen) about ``center`` (x, y).

    With ``center = ((W - 1) / 2, (H - 1) / 2)`` and ``angle = k * pi / 2`` this
    matches ``np.rot90(image, k)`` exactly on a square image.
    """
    r = as_rects(rects).copy()
    cx, cy = center
    dx, dy = r[:, 0] - cx, r[:, 1] - cy
    ca, sa = math.cos(angle), math.sin(angle)
    r[:, 0] = cx + dx * ca + dy * sa
    r[:, 1] = cy - dx * sa + dy * ca
    r[:, 2] = fold_angle(r[:, 2] + angle)
    return r


def crop_resize_rects(rects, left: float, top: float, factor: float) -> np.ndarray:
    """The rectangles after cropping the image at ``(left, top)`` and resizing the crop by ``factor``.

    Pixel centres map as ``cv2.resize`` maps them: ``x' = (x - left + 0.5) * factor - 0.5``.
    """
    return offset_rects(scale_rects(offset_rects(rects, 0.5 - left, 0.5 - top), factor), -0.5, -0.5)


def zoom_rects(rects, factor: float, center: tuple[float, float]) -> np.ndarray:
    """The rectangles after keeping the central ``factor`` of the image and resizing it back."""
    if not 0 < factor <= 1:
        raise ValueError(f"zoom factor must be in (0, 1], got {factor}")
    r = as_rects(rects).copy()
    cx, cy = center
    r[:, 0] = cx + (r[:, 0] - cx) / factor
    r[:, 1] = cy + (r[:, 1] - cy) / factor
    r[:, 3:5] /= factor
    return r


def rect_footprint(rect, shape: tuple[int, int], *, grow: float = 0.0) -> np.ndarray:
    """H x W bool: the pixels whose centres lie in one rectangle ``[x, y, angle, opening, jaw]``, its
    sides moved out by ``grow`` px (a square-cornered growth)."""
    h, w = shape
    x, y, a, opening, jaw = (float(v) for v in as_rects(rect)[0])
    half_s, half_t = opening / 2.0 + grow, jaw / 2.0 + grow
    out = np.zeros((h, w), dtype=bool)
    reach = math.hypot(half_s, half_t) + 1
    x0, x1 = max(int(math.floor(x - reach)), 0), min(int(math.ceil(x + reach)) + 1, w)
    y0, y1 = max(int(math.floor(y - reach)), 0), min(int(math.ceil(y + reach)) + 1, h)
    if x0 >= x1 or y0 >= y1:
        return out
    u, v = (ax[0] for ax in _axes(np.array([a])))
    xs, ys = np.meshgrid(np.arange(x0, x1) - x, np.arange(y0, y1) - y)
    s = xs * u[0] + ys * u[1]
    t = xs * v[0] + ys * v[1]
    out[y0:y1, x0:x1] = (np.abs(s) <= half_s) & (np.abs(t) <= half_t)
    return out


# --------------------------------------------------------------------------- label maps


def draw_label_maps(rects, shape: tuple[int, int], width_scale: float) -> np.ndarray:
    """Training targets ``(4, H, W)`` float32: quality, cos 2a, sin 2a, opening / width_scale.

    Each rectangle marks the pixels whose centres lie in its central third along
    the opening axis (full jaw width); later rectangles overwrite angle and
    width where they overlap, as in the reference. Opening is clipped to
    ``[0, width_scale]`` before normalising.
    """
    h, w = shape
    maps = np.zeros((4, h, w), dtype=np.float32)
    r = as_rects(rects)
    if len(r) == 0:
        return maps
    u, v = _axes(r[:, 2])
    for (x, y, a, opening, jaw), uu, vv in zip(r, u, v):
        half_s, half_t = opening / 6.0, jaw / 2.0
        reach = math.hypot(half_s, half_t) + 1
        x0, x1 = max(int(math.floor(x - reach)), 0), min(int(math.ceil(x + reach)) + 1, w)
        y0, y1 = max(int(math.floor(y - reach)), 0), min(int(math.ceil(y + reach)) + 1, h)
        if x0 >= x1 or y0 >= y1:
            continue
        xs, ys = np.meshgrid(np.arange(x0, x1) - x, np.arange(y0, y1) - y)
        s = xs * uu[0] + ys * uu[1]
        t = xs * vv[0] + ys * vv[1]
        inside = (np.abs(s) <= half_s) & (np.abs(t) <= half_t)
        if not inside.any():
            continue
        region = (slice(y0, y1), slice(x0, x1))
        maps[0][region][inside] = 1.0
        maps[1][region][inside] = math.cos(2 * a)
        maps[2][region][inside] = math.sin(2 * a)
        maps[3][region][inside] = min(max(opening, 0.0), width_scale) / width_scale
    return maps


# --------------------------------------------------------------------------- decoding


def _gaussian_kernel1d(sigma: float, device, dtype) -> torch.Tensor:
    radius = max(int(4.0 * sigma + 0.5), 1)  # skimage/scipy truncate at 4 sigma
    xs = torch.arange(-radius, radius + 1, device=device, dtype=dtype)
    k = torch.exp(-0.5 * (xs / sigma) ** 2)
    return k / k.sum()


def gaussian_blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of ``B x C x H x W`` with edge-replicating borders."""
    if sigma <= 0:
        return x
    k = _gaussian_kernel1d(sigma, x.device, x.dtype)
    r = (k.numel() - 1) // 2
    b, c, h, w = x.shape
    y = x.reshape(b * c, 1, h, w)
    y = F.conv2d(F.pad(y, (r, r, 0, 0), mode="replicate"), k.view(1, 1, 1, -1))
    y = F.conv2d(F.pad(y, (0, 0, r, r), mode="replicate"), k.view(1, 1, -1, 1))
    return y.reshape(b, c, h, w)


def smooth_maps(quality: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor, width: torch.Tensor,
                *, width_scale: float, sigmas: tuple[float, float, float] = (2.0, 2.0, 1.0)
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Reference post-processing: ``(quality, angle, opening_px)`` maps, each ``B x 1 x H x W``.

    Quality is blurred with sigma 2, the angle with sigma 2 and the width with
    sigma 1, as the reference. The angle is blurred through its cos 2a / sin 2a
    components rather than as a raw angle, which gives the same result away
    from +-90 degrees and avoids the reference's wrap-around error there.
    Widths are decoded as ``width * width_scale`` (the inverse of the encoding).
    """
    sq, sa, sw = sigmas
    q = gaussian_blur(quality, sq)
    angle = 0.5 * torch.atan2(gaussian_blur(sin, sa), gaussian_blur(cos, sa))
    opening = gaussian_blur(width, sw) * width_scale
    return q, angle, opening


#: the two ways to read a grasp off the maps and score it (``qfaap eval --o-acc-protocol``)
O_ACC_PROTOCOLS = ("exact", "reference")
#: the GR-ConvNet / QFAAP / GG-CNN evaluation code decodes the width map x 150 at every input size
REFERENCE_WIDTH_SCALE = 150.0
#: ... and takes its peak at least 20 px inside the image (skimage's peak_local_max, min_distance 20)
REFERENCE_BORDER = 20


def check_o_acc_protocol(name: str) -> str:
    if name not in O_ACC_PROTOCOLS:
        raise ValueError(f"unknown O-ACC protocol {name!r}; use one of {', '.join(O_ACC_PROTOCOLS)}")
    return name


def smooth_maps_reference(quality: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor, width: torch.Tensor
                          ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The authors' post-processing, as their evaluation code does it: ``(quality, angle, opening_px)``.

    The raw angle map atan2(sin, cos)/2 is blurred (sigma 2), so +90 and -90 degrees average to 0 where
    they meet, and the width map is decoded x 150 whatever the input size (their labels are width / (S/2)).
    """
    q = gaussian_blur(quality, 2.0)
    angle = gaussian_blur(0.5 * torch.atan2(sin, cos), 2.0)
    opening = gaussian_blur(width * REFERENCE_WIDTH_SCALE, 1.0)
    return q, angle, opening


def peak_pixels(q: torch.Tensor, *, k: int = 1, min_distance: int = 20, threshold: float = 0.2,
                border: int = 0) -> list[torch.Tensor]:
    """Top-``k`` local maxima of ``B x 1 x H x W`` quality, at least ``min_distance`` apart.

    Returns one ``(n, 2)`` long tensor of (row, col) per image, best first;
    ``n < k`` when fewer peaks exceed ``threshold``. With ``border`` 0 the
    top-1 is the global maximum, wherever it lies. ``border`` > 0 is the
    reference's peak (skimage's ``peak_local_max`` with its default
    ``exclude_border``): a pixel that is the maximum of its ``2·min_distance+1``
    window and lies at least ``border`` pixels inside the image.
    """
    b, _, h, w = q.shape
    if border > 0:
        return _peaks_inside(q, k=k, min_distance=min_distance, threshold=threshold, border=border)
    if k == 1:
        flat = q.reshape(b, -1)
        val, idx = flat.max(dim=1)
        out = []
        for i in range(b):
            if val[i] > threshold:
                out.append(torch.stack([idx[i] // w, idx[i] % w]).view(1, 2))
            else:
                out.append(torch.zeros((0, 2), dtype=torch.long, device=q.device))
        return out
    return _peaks_inside(q, k=k, min_distance=min_distance, threshold=threshold, border=0)


def _peaks_inside(q: torch.Tensor, *, k: int, min_distance: int, threshold: float, border: int
                  ) -> list[torch.Tensor]:
    """Local maxima of their window, above ``threshold``, ``border`` px inside, greedily ``min_distance`` apart."""
    b, _, h, w = q.shape
    size = 2 * min_distance + 1
    # max pooling pads with -inf, which gives the same maxima as skimage's edge-replicating filter
    pooled = F.max_pool2d(q, size, stride=1, padding=min_distance)
    candidates = (q == pooled) & (q > threshold)
    if border > 0:
        inside = torch.zeros_like(candidates)
        inside[..., border:h - border, border:w - border] = True
        candidates &= inside
    out = []
    for i in range(b):
        rows, cols = torch.nonzero(candidates[i, 0], as_tuple=True)
        vals = q[i, 0, rows, cols]
        order = torch.argsort(vals, descending=True)
        kept: list[tuple[int, int]] = []
        for j in order.tolist():
            r, c = int(rows[j]), int(cols[j])
            if all(max(abs(r - kr), abs(c - kc)) > min_distance for kr, kc in kept):
                kept.append((r, c))
                if len(kept) == k:
                    break
        out.append(torch.tensor(kept, dtype=torch.long, device=q.device).view(-1, 2))
    return out


def decode_grasps(quality, cos, sin, width, *, width_scale: float, k: int = 1, min_distance: int = 20,
                  threshold: float = 0.2, smooth: bool = True, protocol: str = "exact") -> list[np.ndarray]:
    """Network maps -> the top-``k`` grasps per image.

    Accepts tensors or arrays of shape ``B x 1 x H x W``, ``B x H x W`` or
    ``H x W``. Returns a list (one per image) of ``(n, 6)`` arrays
    ``[x, y, angle, opening, jaw, score]`` with ``jaw = opening / 2`` as the
    reference; ``n`` is 0 when no pixel exceeds ``threshold``.

    ``protocol="exact"`` (qfaap's): cos/sin blurred before the angle, the width
    decoded with ``width_scale`` (the label scale), the global peak.
    ``"reference"`` (the authors' evaluation code): :func:`smooth_maps_reference`
    and the peak :data:`REFERENCE_BORDER` px inside; ``width_scale`` and
    ``smooth`` are ignored there.
    """
    maps = []
    for m in (quality, cos, sin, width):
        t = torch.as_tensor(m).detach().float()
        while t.dim() < 4:
            t = t.unsqueeze(0)
        maps.append(t)
    border = 0
    if check_o_acc_protocol(protocol) == "reference":
        q, angle, opening = smooth_maps_reference(*maps)
        border = REFERENCE_BORDER
    elif smooth:
        q, angle, opening = smooth_maps(*maps, width_scale=width_scale)
    else:
        q = maps[0]
        angle = 0.5 * torch.atan2(maps[2], maps[1])
        opening = maps[3] * width_scale
    peaks = peak_pixels(q, k=k, min_distance=min_distance, threshold=threshold, border=border)
    results = []
    for i, rc in enumerate(peaks):
        if len(rc) == 0:
            results.append(np.zeros((0, 6)))
            continue
        rows, cols = rc[:, 0], rc[:, 1]
        a = angle[i, 0, rows, cols]
        o = opening[i, 0, rows, cols]
        s = q[i, 0, rows, cols]
        g = torch.stack([cols.to(a.dtype), rows.to(a.dtype), a, o, o / 2, s], dim=1).cpu().numpy()
        g[:, 2] = fold_angle(g[:, 2])
        results.append(g.astype(np.float64))
    return results
