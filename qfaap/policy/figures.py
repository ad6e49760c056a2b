"""Pictures like Fig. 9 / 10: frame, hand mask, and each method's quality map and chosen grasp (OpenCV only)."""

from __future__ import annotations

from typing import Mapping, Sequence

import cv2
import numpy as np

from ..grasp import rects_to_corners
from ..plots import outline, overlay_grid, quality_image
from .methods import method_label

JAW_COLOR = (0, 90, 255)       # the gripper plates
AXIS_COLOR = (255, 40, 40)     # the opening sides
HAND_COLOR = (0, 230, 0)


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """H×W×3 float in [0, 1] or uint8 -> contiguous uint8 RGB."""
    a = np.asarray(rgb)
    if a.dtype != np.uint8:
        a = (np.clip(a, 0.0, 1.0) * 255.0).round().astype(np.uint8)
    return np.ascontiguousarray(a[..., :3])


def draw_grasp(img: np.ndarray, grasp: np.ndarray | None, *, thickness: int = 2) -> np.ndarray:
    """``img`` (uint8 RGB) with a grasp rectangle ``[x, y, angle, opening, jaw, ...]``: jaws thick, centre dot."""
    out = np.ascontiguousarray(img.copy())
    if grasp is None:
        return out
    g = np.asarray(grasp, dtype=np.float64)[:5].copy()
    g[3] = max(g[3], 2.0)
    g[4] = max(g[4], 2.0)
    c = np.round(rects_to_corners(g[None])[0]).astype(np.int32)
    # p0->p1 is the opening axis; p1->p2 and p3->p0 are the jaws
    cv2.line(out, tuple(c[0]), tuple(c[1]), AXIS_COLOR, 1, cv2.LINE_AA)
    cv2.line(out, tuple(c[2]), tuple(c[3]), AXIS_COLOR, 1, cv2.LINE_AA)
    cv2.line(out, tuple(c[1]), tuple(c[2]), JAW_COLOR, thickness, cv2.LINE_AA)
    cv2.line(out, tuple(c[3]), tuple(c[0]), JAW_COLOR, thickness, cv2.LINE_AA)
    cv2.circle(out, (int(round(g[0])), int(round(g[1]))), 2, (255, 255, 0), -1, cv2.LINE_AA)
    return out


def method_tiles(rgb: np.ndarray, hand_mask: np.ndarray | None, outputs: Mapping, *,
                 quality_range: tuple[float, float] | None = None) -> tuple[list[str], list[list[np.ndarray]]]:
    """Columns and two rows of tiles: (frame | each method's input + grasp), (hand mask | each quality map + grasp).

    All quality maps share one colour range (default: 0 to the largest value
    over the methods) so the pictures compare.
    """
    frame = to_uint8(rgb)
    mask = np.zeros(frame.shape[:2], bool) if hand_mask is None else np.asarray(hand_mask, bool)
    if quality_range is None:
        hi = max([float(np.max(o.quality_raw)) for o in outputs.values()] + [1e-6])
        quality_range = (0.0, hi)
    lo, hi = quality_range
    columns = ["frame"] + [method_label(m) for m in outputs]
    top = [outline(frame, mask, HAND_COLOR)]
    bottom = [np.repeat((mask[..., None] * 255).astype(np.uint8), 3, axis=2)]
    for o in outputs.values():
        top.append(draw_grasp(outline(to_uint8(o.network_input), mask, HAND_COLOR), o.grasp))
        bottom.append(draw_grasp(outline(quality_image(o.quality, lo=lo, hi=hi), mask, HAND_COLOR), o.grasp))
    return columns, [top, bottom]


def methods_figure(rgb: np.ndarray, hand_mask: np.ndarray | None, outputs: Mapping, *, tile: int | None = None,
                   title_rows: Sequence[str] | None = None) -> np.ndarray:
    """One labelled picture of :func:`method_tiles` (uint8 RGB)."""
    columns, rows = method_tiles(rgb, hand_mask, outputs)
    tile = tile or max(160, int(np.asarray(rgb).shape[0]))
    grid = overlay_grid(columns, rows, tile=tile)
    if title_rows:
        band = np.full((18 * len(title_rows) + 6, grid.shape[1], 3), 255, np.uint8)
        for i, line in enumerate(title_rows):
            cv2.putText(band, line, (6, 16 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        grid = np.concatenate([band, grid], axis=0)
    return grid
