"""The table plane and the objects that touch the hand, from a depth image alone (no object labels).

Three steps, each usable alone:

1. :func:`fit_table_plane`: RANSAC over the depth image deprojected with the
   intrinsics (Eq. 15), then a least-squares refit on the inliers. The table
   is the dominant plane of a tabletop view; the hand's pixels are left out.
2. :func:`height_above_plane`: each pixel's signed distance (m) from that
   plane, positive towards the camera.
3. :func:`touching_seeds`: what rests against the hand: pixels above the
   table within ``touch`` of the hand in the image, whatever the height step
   between the two.
4. :func:`grow_region`: from those seeds over 4-neighbours that also stand
   above the table and whose z-depth differs from the neighbour they are
   reached from by at most ``jump``. A larger step (the edge of one object
   against another, an object's side wall seen steeply) stops it, and the
   bare table never joins.

:func:`adjacent_region` chains them, which is what the ``adjacent-sz``
methods of :mod:`qfaap.policy` zero. Numpy in, numpy out; nothing prints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import QfaapError
from ..sim.camera import Intrinsics

__all__ = ["TabletopError", "Plane", "deproject", "fit_table_plane", "height_above_plane", "touching_seeds",
           "grow_region", "adjacent_region"]


class TabletopError(QfaapError, ValueError):
    """A depth image that holds no table plane (too few valid pixels, no dominant plane)."""


@dataclass(frozen=True)
class Plane:
    """``normal . X + offset = 0`` in the camera's optical frame; ``normal`` is a unit vector towards the camera."""

    normal: np.ndarray
    offset: float
    inlier_fraction: float

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m) of ``(..., 3)`` points from the plane, positive on the camera's side."""
        return points @ self.normal + self.offset


def _valid(depth: np.ndarray) -> np.ndarray:
    return np.isfinite(depth) & (depth > 0)


def deproject(depth: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """H x W x 3 optical-frame points of a z-depth image (Eq. 15); invalid depths give nan."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    z = np.where(_valid(depth), depth, np.nan).astype(np.float64)
    return np.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z], axis=-1)


def _plane_through(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit normals, offsets and a validity flag of the planes through point triples ``(M, 3, 3)``."""
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    n = n / np.where(ok, norm, 1.0)[:, None]
    return n, -(n * p[:, 0]).sum(axis=1), ok


def _refit(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (total least squares: the scatter matrix's smallest eigenvector) through ``points``."""
    centre = points.mean(axis=0)
    d = points - centre
    _, vecs = np.linalg.eigh(d.T @ d)
    n = vecs[:, 0]
    return n, -float(n @ centre)


def fit_table_plane(depth: np.ndarray, intr: Intrinsics, *, exclude: np.ndarray | None = None,
                    tol: float = 0.003, iters: int = 256, sample: int = 2000, min_inliers: float = 0.2,
                    seed: int = 0) -> Plane:
    """The dominant plane of a z-depth image (m), by RANSAC with a fixed seed, refit on its inliers.

    ``exclude`` (H x W bool, e.g. the hand) is left out. Hypotheses are
    scored on ``sample`` random valid pixels; a point is an inlier within
    ``tol`` m. Raises :class:`TabletopError` when fewer than 3 pixels have a
    depth or the best plane holds less than ``min_inliers`` of them.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise TabletopError(f"depth must be an H x W image, got shape {depth.shape}")
    use = _valid(depth)
    if exclude is not None:
        use &= ~np.asarray(exclude, dtype=bool)
    pts = deproject(depth, intr)[use]
    if len(pts) < 3:
        raise TabletopError(f"the depth image has {len(pts)} valid pixels off the hand; a table plane needs 3")
    rng = np.random.default_rng(seed)
    scored = pts[rng.choice(len(pts), size=sample, replace=False)] if len(pts) > sample else pts
    triples = pts[rng.integers(0, len(pts), size=(iters, 3))]
    normals, offsets, ok = _plane_through(triples)
    counts = (np.abs(scored @ normals.T + offsets[None, :]) < tol).sum(axis=0)
    counts[~ok] = -1
    best = int(np.argmax(counts))
    if counts[best] < 3:
        raise TabletopError("no plane found in the depth image (RANSAC found no three non-collinear inliers)")
    n, c = normals[best], float(offsets[best])
    for _ in range(2):   # refit on every inlier of the current plane, twice (the second pass settles it)
        inl = np.abs(pts @ n + c) < tol
        if inl.sum() < 3:
            break
        n, c = _refit(pts[inl])
    frac = float((np.abs(pts @ n + c) < tol).mean())
    if frac < min_inliers:
        raise TabletopError(f"no dominant plane in the depth image: the best holds {100 * frac:.0f} % of the "
                            f"pixels (at least {100 * min_inliers:.0f} % needed)")
    if c < 0:   # the camera (origin) must lie on the positive side
        n, c = -n, -c
    return Plane(np.asarray(n, dtype=np.float64), c, frac)


def height_above_plane(depth: np.ndarray, intr: Intrinsics, plane: Plane) -> np.ndarray:
    """Signed height (m) of every pixel above ``plane`` (positive towards the camera; nan without depth)."""
    return plane.height(deproject(np.asarray(depth), intr))


def _disc(radius: int) -> np.ndarray:
    r = int(radius)
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    return ((yy * yy + xx * xx) <= r * r).astype(np.uint8)


def touching_seeds(hand: np.ndarray, above: np.ndarray, touch_px: int, *, depth: np.ndarray | None = None,
                   seed_depth: float | None = None) -> np.ndarray:
    """What rests against the hand: ``above``-table pixels within ``touch_px`` of it (the hand excluded).

    Seen from above, an object that touches the hand and one that the hand
    only overhangs a centimetre or more away look the same (the hand's lower
    part is hidden): both count. Measured on 40 ND-ACC and 8 CH-Rate trials
    of the simulator (about 1 px per mm), the objects within 1 cm of the hand
    in 3D lay 1-11.4 px from its mask; most other objects that close to the
    mask were overhung ones, 1 px from it and 1-8 cm away in 3D.

    ``seed_depth`` (m, with ``depth``) tells them apart where the view can:
    a seed must lie within ``seed_depth`` of the depth range of the hand's
    pixels within ``touch_px`` of it, so an object seen far below the hand
    is no seed. The hand's lower part is hidden, though, so a gate also drops
    objects that do touch it: ``scripts/probe_adjacent.py`` measures both
    sides, and the policy keeps the gate off (safety first).
    """
    import cv2

    hand = np.asarray(hand, dtype=bool)
    disc = _disc(max(int(touch_px), 1))
    near = cv2.dilate(hand.astype(np.uint8), disc).astype(bool)
    seeds = near & np.asarray(above, dtype=bool) & ~hand
    if seed_depth is not None:
        if depth is None or not seed_depth >= 0:
            raise TabletopError(f"seed_depth needs the depth image and a value >= 0 m, got {seed_depth!r}")
        z = np.asarray(depth, dtype=np.float32)
        valid_hand = hand & _valid(z)
        nearest = cv2.erode(np.where(valid_hand, z, np.float32(np.inf)), disc, borderValue=np.inf)
        deepest = cv2.dilate(np.where(valid_hand, z, np.float32(-np.inf)), disc, borderValue=-np.inf)
        seeds &= (z >= nearest - seed_depth) & (z <= deepest + seed_depth)
    return seeds


def grow_region(depth: np.ndarray, seeds: np.ndarray, eligible: np.ndarray, *, jump: float) -> np.ndarray:
    """``seeds`` grown over 4-neighbours in ``eligible`` whose depth is within ``jump`` (m) of the pixel they
    are reached from (the seeds that are not eligible are dropped)."""
    import cv2

    depth = np.asarray(depth, dtype=np.float32)
    h, w = depth.shape
    if np.shape(seeds) != (h, w) or np.shape(eligible) != (h, w):
        raise TabletopError(f"seed mask {np.shape(seeds)} and eligible mask {np.shape(eligible)} must match the "
                            f"depth image {depth.shape}")
    eligible = np.asarray(eligible, dtype=bool) & _valid(depth)
    # floodFill's floating range compares each pixel with the neighbour it is reached from: exactly the
    # depth-continuity rule. Mask value 1 blocks a pixel, 2 marks the region.
    mask = np.ones((h + 2, w + 2), np.uint8)
    mask[1:-1, 1:-1] = ~eligible
    img = np.where(eligible, depth, 0).astype(np.float32)
    flags = 4 | cv2.FLOODFILL_MASK_ONLY | (2 << 8)
    for r, c in np.argwhere(np.asarray(seeds, dtype=bool) & eligible):
        if mask[r + 1, c + 1] == 0:
            cv2.floodFill(img, mask, (int(c), int(r)), 0, float(jump), float(jump), flags)
    return mask[1:-1, 1:-1] == 2


def adjacent_region(depth: np.ndarray, hand: np.ndarray, intr: Intrinsics, *, height: float = 0.005,
                    jump: float = 0.008, touch: float = 0.015, plane: Plane | None = None,
                    seed_depth: float | None = None) -> np.ndarray:
    """What touches the hand in a tabletop depth image (H x W bool, the hand excluded).

    ``height``: m above the table plane a pixel must stand; ``jump``: the
    largest depth step (m) the growth crosses; ``touch``: m from the hand
    (converted to pixels at the hand's median depth) within which a pixel
    above the table rests against it (:func:`touching_seeds`). The plane is
    fitted (hand excluded) unless given. The defaults come from the simulator's
    trials (40 ND-ACC, 8 CH-Rate): a 5 mm jump stopped inside steep objects
    (the approached object 90 % covered in 83 % of ND-ACC trials), 8 mm in 97 %,
    and larger jumps covered little more. ``seed_depth``: see :func:`touching_seeds` (off by default).
    """
    depth = np.asarray(depth)
    hand = np.asarray(hand, dtype=bool)
    if depth.shape != hand.shape:
        raise TabletopError(f"hand mask {hand.shape} does not fit the depth image {depth.shape}")
    if not hand.any():
        return np.zeros(hand.shape, dtype=bool)
    if plane is None:
        plane = fit_table_plane(depth, intr, exclude=hand)
    above = (np.nan_to_num(height_above_plane(depth, intr, plane), nan=-np.inf) > height) & ~hand
    valid = _valid(depth)
    z_hand = depth[hand & valid]
    z = float(np.median(z_hand)) if z_hand.size else float(np.median(depth[valid]))
    seeds = touching_seeds(hand, above, int(np.ceil(touch * intr.fx / z)), depth=depth, seed_depth=seed_depth)
    return grow_region(depth, seeds, above, jump=jump)
