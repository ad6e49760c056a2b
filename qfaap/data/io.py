"""Reading the raw files of grasp datasets: images, depth, rectangle text files.

Every reader raises :class:`~qfaap.errors.DatasetError` naming the file, so a
bad file never surfaces as a traceback from deep inside numpy or OpenCV.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from ..errors import DatasetError
from ..grasp import rects_from_corners


def read_image(path: str | Path, kind: str) -> np.ndarray:
    """An image file as OpenCV decodes it (its own dtype and channels, BGR order); ``kind`` names it in errors."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{kind} not found: {path}")
    try:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:   # OpenCV refuses some headers by raising (a TIFF wider than its 2**20 px limit)
        msg = (str(exc).strip().splitlines() or ["cv2.error"])[-1][:160]
        raise DatasetError(f"cannot read {kind} (OpenCV refused it: {msg}): {path}") from None
    if img is None:
        raise DatasetError(f"cannot read {kind} (corrupt or unsupported format): {path}")
    return img


def read_rgb(path: str | Path) -> np.ndarray:
    """An 8-bit image as ``H x W x 3`` RGB uint8."""
    path = Path(path)
    img = read_image(path, "image")
    if img.dtype != np.uint8:
        raise DatasetError(f"expected an 8-bit image, got {img.dtype}: {path}")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def read_depth(path: str | Path, *, scale: float = 1.0) -> np.ndarray:
    """A single-channel depth image as float32 metres (``raw * scale``).

    Float TIFFs (Cornell's generated TIFFs, Jacquard's LZW TIFFs) use
    ``scale=1``; OCID's 16-bit millimetre PNGs use ``scale=1e-3``. Holes are
    left as they are (0, -1 or NaN); :func:`inpaint_depth` fills them.
    """
    path = Path(path)
    img = read_image(path, "depth image")
    if img.ndim == 3:
        if img.shape[2] != 1 and not np.allclose(img[..., 0], img[..., -1]):
            raise DatasetError(f"depth image must have one channel, got {img.shape[2]}: {path}")
        img = img[..., 0]
    return img.astype(np.float32) * np.float32(scale)


def depth_holes(depth: np.ndarray) -> np.ndarray:
    """Invalid depth pixels: non-finite, zero, or negative (Jacquard's stereo depth uses -1)."""
    return ~np.isfinite(depth) | (depth <= 0)


def inpaint_depth(depth: np.ndarray) -> np.ndarray:
    """Fill depth holes with OpenCV's Navier-Stokes inpainting (as GG-CNN's Cornell tools).

    The image is padded by one reflected pixel, scaled by its largest absolute
    value into [-1, 1] for OpenCV's float path, inpainted with radius 1, and
    scaled back. An image without holes is returned unchanged (copied).
    """
    depth = np.asarray(depth, dtype=np.float32)
    holes = depth_holes(depth)
    if not holes.any():
        return depth.copy()
    if holes.all():
        raise DatasetError("depth image has no valid pixel to inpaint from")
    filled = np.where(holes, 0.0, depth).astype(np.float32)
    padded = cv2.copyMakeBorder(filled, 1, 1, 1, 1, cv2.BORDER_DEFAULT)
    mask = cv2.copyMakeBorder(holes.astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_DEFAULT)
    scale = float(np.abs(padded).max())
    out = cv2.inpaint(padded / scale, mask, 1, cv2.INPAINT_NS)
    return (out[1:-1, 1:-1] * scale).astype(np.float32)


def _read_lines(path: Path) -> list[str]:
    if not path.is_file():
        raise DatasetError(f"grasp file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError:
        raise DatasetError(f"grasp file is not text: {path}") from None
    return [ln.strip() for ln in text.splitlines() if ln.strip()]


def read_corner_rects(path: str | Path, *, round_vertices: bool = True) -> np.ndarray:
    """Cornell / OCID rectangle files: 4 ``x y`` lines per rectangle -> ``(N, 5)``.

    Blocks with a NaN vertex are dropped (Cornell has some); CRLF and trailing
    spaces are accepted. Vertices are rounded to integers like the reference
    loaders, so results compare with published numbers.
    """
    path = Path(path)
    lines = _read_lines(path)
    if len(lines) % 4:
        raise DatasetError(f"grasp file has {len(lines)} lines, not a multiple of 4 (x y per vertex): {path}")
    pts = []
    for n, ln in enumerate(lines, 1):
        parts = ln.split()
        if len(parts) != 2:
            raise DatasetError(f"{path}:{n}: expected 'x y', got {ln!r}")
        try:
            pts.append((float(parts[0]), float(parts[1])))
        except ValueError:
            raise DatasetError(f"{path}:{n}: not a number in {ln!r}") from None
    corners = np.asarray(pts, dtype=np.float64).reshape(-1, 4, 2)
    corners = corners[np.isfinite(corners).all(axis=(1, 2))]
    if round_vertices:
        corners = np.round(corners)
    return rects_from_corners(corners)


def write_corner_rects(rects_corners: np.ndarray) -> str:
    """Text of a Cornell / OCID rectangle file from ``(N, 4, 2)`` corners (CRLF, as the originals)."""
    lines = [f"{x:.2f} {y:.2f}" for x, y in np.asarray(rects_corners).reshape(-1, 2)]
    return "".join(ln + "\r\n" for ln in lines)


def read_jacquard_rects(path: str | Path) -> np.ndarray:
    """Jacquard ``x;y;theta_deg;opening;jaw`` lines -> ``(N, 5)`` on the 1024 grid.

    Jacquard's theta is measured in y-down coordinates, so the on-screen
    counter-clockwise angle is ``-theta``. Jaw-size duplicates are all kept.
    """
    path = Path(path)
    rows = []
    for n, ln in enumerate(_read_lines(path), 1):
        parts = ln.split(";")
        if len(parts) != 5:
            raise DatasetError(f"{path}:{n}: expected 'x;y;theta;opening;jaw', got {ln!r}")
        try:
            x, y, theta, opening, jaw = map(float, parts)
        except ValueError:
            raise DatasetError(f"{path}:{n}: not a number in {ln!r}") from None
        if not all(math.isfinite(v) for v in (x, y, theta, opening, jaw)):
            continue
        rows.append((x, y, -math.radians(theta), opening, jaw))
    arr = np.asarray(rows, dtype=np.float64).reshape(-1, 5)
    arr[:, 2] = (arr[:, 2] + np.pi / 2) % np.pi - np.pi / 2
    return arr
