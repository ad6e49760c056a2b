"""Cornell point clouds (PCD v0.7 ASCII, millimetres) -> GG-CNN-style depth TIFFs.

The depth of a pixel is the Euclidean distance of its point from the PCD
origin (the robot base, not the camera), in metres; pixels without a point are
inpainted. This matches the ``pcdXXXXd.tiff`` files GG-CNN's tools write.
"""

from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import DatasetError
from ..fileio import atomic_imwrite
from .io import inpaint_depth

CORNELL_SHAPE = (480, 640)
_PCD = re.compile(r"^pcd(\d{4})\.txt$")


def read_pcd_points(path: str | Path) -> np.ndarray:
    """The ``(N, 5)`` rows ``x y z rgb index`` of an ASCII PCD file, parsed by NumPy in one call."""
    path = Path(path)
    try:
        text = path.read_text(encoding="ascii", errors="strict")
    except FileNotFoundError:
        raise DatasetError(f"point cloud not found: {path}") from None
    except UnicodeDecodeError:
        raise DatasetError(f"point cloud is not an ASCII PCD file: {path}") from None
    marker = re.search(r"^DATA\s+(\w+)\s*$", text, flags=re.MULTILINE)
    if marker is None:
        raise DatasetError(f"point cloud has no 'DATA' header line: {path}")
    if marker.group(1).lower() != "ascii":
        raise DatasetError(f"point cloud is DATA {marker.group(1)}, only ascii is supported: {path}")
    body = text[marker.end():]
    try:
        pts = np.loadtxt(io.StringIO(body), dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise DatasetError(f"point cloud {path}: {str(exc).splitlines()[0]}") from None
    if pts.size == 0:
        raise DatasetError(f"point cloud has no points: {path}")
    if pts.shape[1] != 5:
        raise DatasetError(f"point cloud rows must be 'x y z rgb index', got {pts.shape[1]} columns: {path}")
    return pts


def pcd_to_depth(path: str | Path, shape: tuple[int, int] = CORNELL_SHAPE) -> np.ndarray:
    """Depth image (float32 metres, inpainted) from a Cornell point cloud."""
    pts = read_pcd_points(path)
    h, w = shape
    index = pts[:, 4].astype(np.int64)
    ok = (index >= 0) & (index < h * w) & np.isfinite(pts[:, :3]).all(axis=1)
    if not ok.any():
        raise DatasetError(f"point cloud {path}: no point has a pixel index inside {w}x{h}")
    depth = np.zeros(h * w, np.float32)
    depth[index[ok]] = np.linalg.norm(pts[ok, :3], axis=1) / 1000.0
    return inpaint_depth(depth.reshape(h, w))


def find_point_clouds(root: str | Path) -> list[Path]:
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"Cornell root not found: {root}")
    return sorted(p for p in root.rglob("pcd*.txt") if _PCD.match(p.name))


def prepare_cornell(root: str | Path, *, overwrite: bool = False) -> Iterator[tuple[Path, bool]]:
    """Write ``pcdXXXXd.tiff`` beside every ``pcdXXXX.txt`` under ``root``.

    Yields ``(tiff_path, written)`` per point cloud; existing TIFFs are skipped
    (``written=False``) unless ``overwrite``. Each TIFF is written atomically,
    so an interrupted run resumes where it stopped.
    """
    clouds = find_point_clouds(root)
    if not clouds:
        raise DatasetError(f"no Cornell point clouds (pcdXXXX.txt) found under {root}")
    for pcd in clouds:
        tiff = pcd.with_name(pcd.name[:-4] + "d.tiff")
        if tiff.exists() and not overwrite:
            yield tiff, False
            continue
        atomic_imwrite(tiff, pcd_to_depth(pcd), rgb=False)
        yield tiff, True
