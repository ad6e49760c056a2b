"""Image-space pieces of domain randomisation: procedural textures and sensor effects.

Every function here is pure: arrays in, new arrays out, randomness only from
the ``np.random.Generator`` passed in. Nothing knows about PyBullet, so each
piece is tested on synthetic arrays; :mod:`qfaap.sim.randomize` decides what
to draw and where to apply it.

Conventions: RGB is ``H x W x 3`` float32 in 0-255 while effects are chained
(:func:`to_uint8` ends the chain); depth is ``H x W`` float32 metres; masks
are boolean ``H x W``. Texture functions take world coordinates ``(N, D)`` in
metres (D = 2 for the table plane, 3 for object surfaces), so a texture lies
on the surface and keeps its size whatever the camera does.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

#: the procedural textures :func:`texture` knows
TEXTURES = ("noise", "stripes", "wood", "speckle")

#: the largest random lattice one noise octave may draw (cells); finer octaves are dropped beyond it
MAX_LATTICE = 2_000_000


# --------------------------------------------------------------------------------------------- textures

def value_noise(coords: np.ndarray, cell: float, rng: np.random.Generator, octaves: int = 3) -> np.ndarray:
    """Smooth noise in [0, 1] at points ``coords`` (N, D): random values on a lattice of ``cell`` metres.

    Octave k uses cells of ``cell / 2**k`` with half the weight of the one
    before (fractal value noise); values are blended with a smoothstep, so the
    noise is continuous.
    """
    coords = np.asarray(coords, dtype=np.float64)
    if not len(coords):
        return np.zeros(0)
    total = np.zeros(len(coords))
    weight = 0.0
    for k in range(max(1, int(octaves))):
        g = coords / (float(cell) / 2 ** k)
        base = np.floor(g)
        idx = (base - base.min(axis=0)).astype(np.int64)
        shape = tuple(int(s) + 2 for s in idx.max(axis=0))
        if k and math.prod(shape) > MAX_LATTICE:
            break   # a finer octave would cost more than it shows
        lattice = rng.random(shape)
        t = g - base
        t = t * t * (3.0 - 2.0 * t)
        val = np.zeros(len(coords))
        for corner in itertools.product((0, 1), repeat=g.shape[1]):
            w = np.prod([t[:, d] if c else 1.0 - t[:, d] for d, c in enumerate(corner)], axis=0)
            val += w * lattice[tuple(idx[:, d] + c for d, c in enumerate(corner))]
        total += 0.5 ** k * val
        weight += 0.5 ** k
    return total / weight


def _unit(rng: np.random.Generator, dims: int) -> np.ndarray:
    v = rng.normal(size=dims)
    return v / (np.linalg.norm(v) + 1e-12)


def stripes(coords: np.ndarray, cell: float, rng: np.random.Generator) -> np.ndarray:
    """Soft parallel stripes in [-1, 1], period ``2 * cell``, random direction and phase, slightly wavy."""
    coords = np.asarray(coords, dtype=np.float64)
    d = _unit(rng, coords.shape[1])
    phase = rng.uniform(0, 2 * math.pi)
    wobble = (value_noise(coords, 6 * cell, rng, octaves=1) - 0.5) * cell
    return np.sin(math.pi * (coords @ d + wobble) / cell + phase)


def wood_grain(coords: np.ndarray, cell: float, rng: np.random.Generator) -> np.ndarray:
    """Growth rings in [-1, 1]: rings ``2 * cell`` apart around a far-away axis, warped by noise.

    The axis lies 20-60 ring spacings away from the points, so in view the
    rings run as gently curved, nearly parallel grain lines.
    """
    coords = np.asarray(coords, dtype=np.float64)
    dims = coords.shape[1]
    centre = coords.mean(axis=0) if len(coords) else np.zeros(dims)
    axis = _unit(rng, dims)
    origin = centre + _unit(rng, dims) * rng.uniform(40, 120) * cell
    rel = coords - origin
    if dims == 3:   # distance to a line through origin along axis
        r = np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)
    else:           # in the plane: distance to a point
        r = np.linalg.norm(rel, axis=1)
    warp = (value_noise(coords, 8 * cell, rng, octaves=2) - 0.5) * 3 * cell
    s = np.sin(math.pi * (r + warp) / cell)
    return np.sign(s) * np.abs(s) ** 0.6   # sharper dark lines than a sine


def speckle(coords: np.ndarray, cell: float, rng: np.random.Generator, density: float = 0.12) -> np.ndarray:
    """Flecks: about ``density`` of the surface in small spots (size ~``cell / 2``) of -1 (dark) or +1 (light)."""
    coords = np.asarray(coords, dtype=np.float64)
    spots = value_noise(coords, 0.5 * cell, rng, octaves=1)
    tone = value_noise(coords, 0.5 * cell, rng, octaves=1)
    # cut at the quantile: blended value noise is far from uniform, so a fixed level would miss the density
    on = spots >= np.quantile(spots, 1.0 - float(density)) if len(spots) else spots > 1.0
    return np.where(on, np.where(tone > 0.5, 1.0, -1.0), 0.0)


def texture(kind: str, coords: np.ndarray, cell: float, rng: np.random.Generator) -> np.ndarray:
    """Pattern ``kind`` (one of :data:`TEXTURES`) in [-1, 1] at ``coords`` (N, D), feature size ``cell`` m."""
    if kind == "noise":
        return np.clip((value_noise(coords, cell, rng) - 0.5) * 4.0, -1.0, 1.0)
    if kind == "stripes":
        return stripes(coords, cell, rng)
    if kind == "wood":
        return wood_grain(coords, cell, rng)
    if kind == "speckle":
        return speckle(coords, cell, rng)
    raise ValueError(f"unknown texture {kind!r}: use one of {', '.join(TEXTURES)}")


def modulate(rgb: np.ndarray, mask: np.ndarray, pattern: np.ndarray, strength: float) -> np.ndarray:
    """``rgb`` with the pixels of ``mask`` (in row-major order) scaled by ``1 + strength * pattern``.

    Multiplying keeps the renderer's shading, so a textured surface still
    shows its light and dark sides.
    """
    out = np.array(rgb, dtype=np.float32, copy=True)
    factor = (1.0 + float(strength) * np.asarray(pattern, dtype=np.float32)).astype(np.float32)
    out[mask] *= factor[:, None]
    return out


# --------------------------------------------------------------------------------------------- shadows

def splat(shape: tuple[int, int], uv: np.ndarray, close_px: int = 1) -> np.ndarray:
    """A boolean mask of the pixels hit by points ``uv`` (N, 2) = (column, row), gaps closed by ``close_px``."""
    import cv2

    H, W = shape
    out = np.zeros((H, W), np.uint8)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    u, v = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    out[v[ok], u[ok]] = 1
    if close_px > 0:
        k = np.ones((2 * close_px + 1, 2 * close_px + 1), np.uint8)
        out = cv2.morphologyEx(out, cv2.MORPH_CLOSE, k)
    return out.astype(bool)


def darken(rgb: np.ndarray, shadow: np.ndarray, receiver: np.ndarray, strength: float,
           blur_px: float) -> np.ndarray:
    """Soft shadow: ``receiver`` pixels under the (blurred) ``shadow`` mask lose up to ``strength`` of their light."""
    soft = gaussian_blur(shadow.astype(np.float32), blur_px)
    factor = 1.0 - float(strength) * np.where(receiver, soft, 0.0).astype(np.float32)
    return np.asarray(rgb, dtype=np.float32) * factor[..., None]


# --------------------------------------------------------------------------------------------- RGB sensor

_YIQ = np.array([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], dtype=np.float64)
_LUMA = _YIQ[0].astype(np.float32)


def color_jitter(rgb: np.ndarray, brightness: float = 1.0, contrast: float = 1.0, saturation: float = 1.0,
                 hue_deg: float = 0.0) -> np.ndarray:
    """Brightness, contrast and saturation factors (1 = unchanged) and a hue turn, in that order.

    Brightness scales every value; contrast scales the distance from the
    image's mean grey; saturation the distance from each pixel's own grey
    (0 gives a grey image); the hue turns the chroma plane of YIQ by
    ``hue_deg`` degrees, which keeps each pixel's luma.
    """
    x = np.asarray(rgb, dtype=np.float32) * np.float32(brightness)
    grey = x @ _LUMA
    mean = float(grey.mean()) if grey.size else 0.0
    x = (x - mean) * np.float32(contrast) + mean
    grey = (x @ _LUMA)[..., None]
    x = grey + (x - grey) * np.float32(saturation)
    if hue_deg:
        a = math.radians(float(hue_deg))
        turn = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
        m = (np.linalg.inv(_YIQ) @ turn @ _YIQ).astype(np.float32)
        x = x @ m.T
    return x.astype(np.float32)


def gaussian_blur(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """A Gaussian blur of ``sigma_px`` pixels (a float32 copy; no blur at 0)."""
    import cv2

    img = np.asarray(img, dtype=np.float32)
    if sigma_px <= 0:
        return img.copy()
    return cv2.GaussianBlur(img, (0, 0), float(sigma_px), borderType=cv2.BORDER_REFLECT)


def rgb_noise(rgb: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Additive Gaussian noise of ``sigma`` 8-bit levels, independent per pixel and channel."""
    rgb = np.asarray(rgb, dtype=np.float32)
    if sigma <= 0:
        return rgb.copy()
    return rgb + rng.normal(0.0, float(sigma), size=rgb.shape).astype(np.float32)


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """Round and clip a float image to uint8."""
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------------------------- depth sensor

def depth_noise(depth: np.ndarray, sigma_m: float, rng: np.random.Generator) -> np.ndarray:
    """Additive Gaussian depth noise of ``sigma_m`` metres per pixel."""
    depth = np.asarray(depth, dtype=np.float32)
    if sigma_m <= 0:
        return depth.copy()
    return depth + rng.normal(0.0, float(sigma_m), size=depth.shape).astype(np.float32)


def edge_dropout(depth: np.ndarray, threshold_m: float, width_px: float, prob: float,
                 rng: np.random.Generator, side: int = 1) -> np.ndarray:
    """Holes beside depth edges, as a structured-light sensor loses them (a boolean mask).

    The projector sits beside the camera along the image rows, so a surface
    just beside a nearer one, on one side, gets no pattern: a pixel drops out
    (with probability ``prob``) when a pixel up to ``width_px`` columns away
    towards ``side`` (+1: to its right, -1: to its left) is nearer by more
    than ``threshold_m``.
    """
    depth = np.asarray(depth, dtype=np.float32)
    shadow = np.zeros(depth.shape, bool)
    if prob <= 0 or width_px <= 0:
        return shadow
    W = depth.shape[1]
    for k in range(1, max(1, int(round(width_px))) + 1):
        if k >= W:
            break
        if side > 0:    # compare each pixel with the one k columns to its right
            shadow[:, :-k] |= depth[:, :-k] - depth[:, k:] > threshold_m
        else:
            shadow[:, k:] |= depth[:, k:] - depth[:, :-k] > threshold_m
    return shadow & (rng.random(depth.shape) < prob)


def blob_holes(shape: tuple[int, int], share: float, size_px: float, rng: np.random.Generator) -> np.ndarray:
    """Irregular blobs (about ``size_px`` across) covering ``share`` of the image (a boolean mask).

    The blobs are the ``share * H * W`` highest pixels of smoothed white
    noise, so the share is exact whatever the blob size.
    """
    H, W = shape
    n = int(round(float(share) * H * W))
    if n <= 0:
        return np.zeros((H, W), bool)
    field = gaussian_blur(rng.random((H, W)).astype(np.float32), max(0.5, 0.5 * float(size_px)))
    flat = field.reshape(-1)
    order = np.argsort(-flat, kind="stable")   # exactly n pixels, ties broken by position
    out = np.zeros(H * W, bool)
    out[order[:n]] = True
    return out.reshape(H, W)


def punch_holes(depth: np.ndarray, holes: np.ndarray, value: float = 0.0) -> np.ndarray:
    """``depth`` with ``holes`` set to ``value`` (0 or NaN: what the loaders treat as missing)."""
    out = np.array(depth, dtype=np.float32, copy=True)
    out[holes] = value
    return out
