"""Procedural toy grasp scenes: boxes on a table, with antipodal rectangles across each box.

For tests, smoke runs and CPU tutorials where no real dataset (or the
simulator) is wanted: seconds to write, learnable in a few hundred steps, and
stored in the real Cornell layout so the real loader reads them.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from ..grasp import fold_angle, rects_to_corners

TABLE_DEPTH = 0.7


def toy_scene(rng: np.random.Generator, size: int = 64, n_objects: tuple[int, int] = (1, 3)
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One scene: RGB uint8 ``size x size x 3``, depth float32 metres, rectangles ``(N, 5)``."""
    rgb = np.full((size, size, 3), rng.integers(90, 140), np.int16)
    rgb += rng.integers(-12, 13, (size, size, 1), dtype=np.int16)
    depth = np.full((size, size), TABLE_DEPTH, np.float32)
    rects = []
    for _ in range(int(rng.integers(n_objects[0], n_objects[1] + 1))):
        long_side = rng.uniform(0.25, 0.45) * size
        short_side = rng.uniform(0.10, 0.18) * size
        phi = rng.uniform(-math.pi / 2, math.pi / 2)  # long axis, CCW on screen
        cx, cy = rng.uniform(0.25, 0.75, 2) * size
        box = rects_to_corners([[cx, cy, phi, long_side, short_side]])[0]
        colour = rng.integers(0, 256, 3)
        cv2.fillConvexPoly(rgb, np.round(box).astype(np.int32), [int(c) for c in colour])
        cv2.fillConvexPoly(depth, np.round(box).astype(np.int32), float(TABLE_DEPTH - rng.uniform(0.02, 0.06)))
        u = np.array([math.cos(phi), -math.sin(phi)])
        for offset in (-0.25, 0.0, 0.25):
            gx, gy = np.array([cx, cy]) + offset * long_side * u
            rects.append([gx, gy, float(fold_angle(phi + math.pi / 2)), short_side * 1.4 + 2,
                          max(3.0, 0.2 * long_side)])
    return np.clip(rgb, 0, 255).astype(np.uint8), depth, np.asarray(rects, np.float64)


def write_toy_cornell(root: str | Path, n: int, *, size: int = 64, seed: int = 0, first_id: int = 100) -> Path:
    """Write ``n`` toy scenes under ``root`` in the Cornell layout; returns ``root``."""
    from .cornell import write_cornell_sample

    rng = np.random.default_rng(seed)
    for i in range(n):
        rgb, depth, rects = toy_scene(rng, size)
        write_cornell_sample(root, first_id + i, rgb, depth, rects)
    return Path(root)
