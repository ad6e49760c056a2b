"""What a tabletop depth frame says, read once per frame in named steps: the table, the objects, what touches
the hand, the free objects, and the points the 3D check tests.

Steps (each a function, chained by :func:`read_scene`; numpy in, numpy out):

1. :func:`table_plane`: the dominant plane of the depth image, the hand left out
   (:func:`qfaap.policy.tabletop.fit_table_plane`).
2. :func:`object_pixels`: what stands at least ``min_height`` above it, off the hand.
3. :func:`touching_objects`: the objects that touch the hand, judged in 3D. Seen from above, a hand that
   rests against an object and a forearm that passes a few centimetres over one look alike in the image
   (the hand's underside is hidden), so the test is made in the table's frame: an object pixel touches the
   hand where a hand point lies within ``touch_mm`` of it along the table *and* the hand's underside there
   is not clear above the object's top. The underside is the hand's seen surface less its thickness, taken
   as the local width of the hand mask (the widest disc in the mask that covers the pixel: a finger or a
   forearm is about as thick as it is wide; a flat palm is thinner than wide, so the rule errs towards
   "touching" there). Where the hand's surface runs steeply down (a finger pointing at the table) its hidden
   part may reach the table, so its underside is taken there. The whole connected surface of a touching
   object is left out, whatever depth steps it has.
4. :func:`free_objects`: the object pixels that do not touch the hand and lie further than the clearance
   from every hand point (in 3D).
5. :func:`scene_points`: the hand's points and the rest, for the 3D check (:mod:`qfaap.policy.gripper`);
   optionally (``hand_beyond_view_mm``) the hand's continuation past the edge of the view
   (:func:`beyond_view_points`).

The policy (:mod:`qfaap.policy.grasp_policy`) reads a frame through :func:`read_scene`; the same steps run
on simulated and recorded frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..sim.camera import Intrinsics
from .tabletop import Plane, deproject, fit_table_plane, height_above_plane

__all__ = ["Scene3D", "SceneReading", "table_plane", "object_pixels", "touching_objects", "free_objects",
           "scene_points", "beyond_view_points", "read_scene", "hand_thickness", "local_width_px", "steep_hand"]


@dataclass(frozen=True)
class Scene3D:
    """A frame's points for the check: the hand's seen surface and the rest (objects, table), camera frame (m)."""

    hand: np.ndarray      # (N, 3)
    other: np.ndarray     # (M, 3), subsampled
    points: np.ndarray    # H×W×3 (nan where the depth is invalid)


@dataclass(frozen=True)
class SceneReading:
    """One frame read (:func:`read_scene`); a field is None when no asked method needed it."""

    points: np.ndarray                   # H×W×3 camera-frame points (nan: no depth)
    plane: Plane | None = None
    height: np.ndarray | None = None     # H×W m above the plane (nan: no depth)
    objects: np.ndarray | None = None    # H×W bool: object surfaces, off the hand
    touching: np.ndarray | None = None   # H×W bool: the objects that touch the hand (whole surfaces)
    free: np.ndarray | None = None       # H×W bool: where the recommended methods may grasp
    scene: Scene3D | None = None


def _valid(depth: np.ndarray) -> np.ndarray:
    return np.isfinite(depth) & (depth > 0)


def table_plane(depth: np.ndarray, hand: np.ndarray | None, intr: Intrinsics) -> Plane:
    """Step 1: the table plane of the frame, the hand left out (:class:`TabletopError` when there is none)."""
    return fit_table_plane(depth, intr, exclude=hand)


def object_pixels(height: np.ndarray, hand: np.ndarray | None, min_height_m: float) -> np.ndarray:
    """Step 2: H×W bool, the pixels at least ``min_height_m`` above the table plane and off the hand."""
    out = np.nan_to_num(height, nan=-np.inf) >= min_height_m
    return out if hand is None else out & ~hand


def local_width_px(mask: np.ndarray, max_px: float = np.inf) -> np.ndarray:
    """H×W (px, 0 off the mask): the diameter of the largest disc inside ``mask`` that covers each pixel (the
    local thickness of the shape: a finger's width on the finger, the palm's on the palm, not the palm's on a
    fingertip beside it), at most ``max_px``."""
    import cv2

    half = cv2.distanceTransform(np.pad(mask, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    out = np.zeros(mask.shape, dtype=np.float32)
    top = int(np.ceil(min(float(half.max()), max_px / 2.0)))
    for r in range(1, top + 1):
        # a pixel within r of a centre whose inscribed disc has radius >= r lies in a disc at least 2r wide
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r - 1, 2 * r - 1))
        out[cv2.dilate((half >= r).astype(np.uint8), disc).astype(bool) & mask] = 2.0 * r
    return np.minimum(out, max_px)


#: the thinnest and the thickest a part of a hand or forearm in view is taken to be: a finger, and a forearm (the
#: simulator's is a 60 mm capsule; a real one near the wrist is thinner). A palm seen wider than this is still
#: taken this thick (it is thinner: the rule errs towards "touching" there)
HAND_THICKNESS_M = (0.015, 0.06)


def hand_thickness(hand: np.ndarray, depth: np.ndarray, intr: Intrinsics, *, where: np.ndarray | None = None,
                   spread_m: float = 0.01) -> np.ndarray:
    """H×W (m, nan off the hand): the hand's local thickness taken as its local width in the mask
    (:func:`local_width_px` at the hand's median depth; a finger or a forearm is about as thick as it is
    wide), the widest within ``spread_m`` (a box corner is no thinner than the box) and within
    :data:`HAND_THICKNESS_M`. ``where``: only the pixels of this mask are needed (the rest may be nan)."""
    import cv2

    z = float(np.median(depth[hand & _valid(depth)])) if (hand & _valid(depth)).any() else 1.0
    px_per_m = intr.fx / z
    thin, thick = HAND_THICKNESS_M
    out = np.full(hand.shape, np.nan)
    rows, cols = np.nonzero(hand if where is None else where & hand)
    if not len(rows):
        return out
    # the widest disc covering a pixel is centred within its own width of it: crop to that reach
    reach = int(np.ceil(thick * px_per_m)) + 2
    r0, c0 = max(0, rows.min() - reach), max(0, cols.min() - reach)
    r1, c1 = min(hand.shape[0], rows.max() + reach + 1), min(hand.shape[1], cols.max() + reach + 1)
    crop = hand[r0:r1, c0:c1]
    width = local_width_px(crop, thick * px_per_m)
    k = max(1, int(round(spread_m * px_per_m)))
    width = cv2.dilate(width, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1)))
    out[r0:r1, c0:c1] = np.where(crop, np.clip(width / px_per_m, thin, thick), np.nan)
    return out


#: where the hand's seen surface rises more steeply than this (m per m, 45 deg) it runs down towards the table
#: (a finger pointing at it): the part below its seen edge is hidden, so its underside is taken at the table
STEEP_SLOPE = 1.0


def steep_hand(hand: np.ndarray, height: np.ndarray, depth: np.ndarray, intr: Intrinsics, *,
               reach_m: float = 0.015) -> np.ndarray:
    """H×W bool: the hand pixels within ``reach_m`` of where its seen surface, away from the mask's edge (whose
    slopes are a limb's sides, not its course), slopes more than :data:`STEEP_SLOPE`."""
    import cv2

    z = float(np.median(depth[hand & _valid(depth)])) if (hand & _valid(depth)).any() else 1.0
    px_per_m = intr.fx / z
    half = cv2.distanceTransform(np.pad(hand, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    interior = (half >= 3) & np.isfinite(height)
    if not interior.any():
        return np.zeros(hand.shape, dtype=bool)
    gy, gx = np.gradient(np.where(interior, height, np.nan))   # nan wherever a neighbour is off the interior
    steep = interior & (np.nan_to_num(np.hypot(gx, gy), nan=0.0) * px_per_m > STEEP_SLOPE)
    k = max(1, int(round(reach_m * px_per_m)))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    return cv2.dilate(steep.astype(np.uint8), disc).astype(bool) & hand


def _in_plane(points: np.ndarray, plane: Plane) -> np.ndarray:
    """``(N, 2)``: points' coordinates along the table plane (an orthonormal basis of it)."""
    n = plane.normal
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    return np.stack([points @ a, points @ b], axis=-1)


def _near_pixels(a: np.ndarray, b: np.ndarray, radius_px: int) -> tuple[np.ndarray, np.ndarray]:
    """The pixels of ``a`` within ``radius_px`` of ``b`` and those of ``b`` within it of ``a`` (image distance)."""
    import cv2

    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    return (a & cv2.dilate(b.astype(np.uint8), disc).astype(bool),
            b & cv2.dilate(a.astype(np.uint8), disc).astype(bool))


def _search_radius_px(distance_m: float, depth: np.ndarray, intr: Intrinsics) -> int:
    """Pixels that surely hold every point within ``distance_m`` (the nearest depth, and the view's slant)."""
    near = float(np.min(depth[_valid(depth)])) if _valid(depth).any() else 0.1
    return max(1, int(math.ceil(1.3 * distance_m * max(intr.fx, intr.fy) / max(near, 1e-3))) + 1)


def _pairs_within(a: np.ndarray, b: np.ndarray, distance: float, chunk: int = 1024) -> np.ndarray:
    """``(len(a),)`` bool: whether each row of ``a`` lies within ``distance`` of a row of ``b`` (Euclidean)."""
    out = np.zeros(len(a), dtype=bool)
    if not len(a) or not len(b):
        return out
    b = b.astype(np.float32)
    for s in range(0, len(a), chunk):
        d2 = ((a[s:s + chunk, None, :].astype(np.float32) - b[None, :, :]) ** 2).sum(-1)
        out[s:s + chunk] = (d2 <= distance * distance).any(axis=1)
    return out


def touching_objects(reading: SceneReading, hand: np.ndarray, depth: np.ndarray, intr: Intrinsics, *,
                     touch_m: float, gap_m: float) -> np.ndarray:
    """Step 3: H×W bool, the object surfaces (connected, from ``reading.objects``) that touch the hand.

    An object pixel is a contact where a hand point lies within ``touch_m`` of it along the table plane and
    the hand's underside there (its seen height less :func:`hand_thickness`; the table where the hand runs
    steeply down, :func:`steep_hand`) is less than ``gap_m`` above the object's seen top; every object surface
    holding a contact is touching.
    """
    import cv2

    objects = reading.objects
    valid = _valid(depth)
    obj_near, hand_near = _near_pixels(objects & valid, hand & valid, _search_radius_px(touch_m, depth, intr))
    if not obj_near.any():
        return np.zeros(hand.shape, dtype=bool)
    lat_o, lat_h = _in_plane(reading.points[obj_near], reading.plane), _in_plane(reading.points[hand_near],
                                                                                reading.plane)
    underside = reading.height[hand_near] - hand_thickness(hand, depth, intr, where=hand_near)[hand_near]
    underside[steep_hand(hand, reading.height, depth, intr)[hand_near]] = -np.inf
    top = reading.height[obj_near]
    _, labels = cv2.connectedComponents(objects.astype(np.uint8), connectivity=8)
    touching = [lab for lab in np.unique(labels[obj_near])
                if _has_contact(lat_o[labels[obj_near] == lab], top[labels[obj_near] == lab], lat_h, underside,
                                touch_m, gap_m)]
    return objects & np.isin(labels, touching)


def _has_contact(lat_o: np.ndarray, top: np.ndarray, lat_h: np.ndarray, underside: np.ndarray, touch_m: float,
                 gap_m: float, chunk: int = 1024) -> bool:
    """Whether an object point (along the table ``lat_o``, seen top ``top``) has a hand point within ``touch_m``
    along the table whose underside is less than ``gap_m`` above it; only hand points low enough for the
    highest top and within reach of the object's bounding box are tried, and the search stops at the first
    contact."""
    near = ((underside < top.max() + gap_m) & (lat_h >= lat_o.min(axis=0) - touch_m).all(axis=1)
            & (lat_h <= lat_o.max(axis=0) + touch_m).all(axis=1))
    lat_h, underside = lat_h[near], underside[near]
    if not len(lat_h):
        return False
    for s in range(0, len(top), chunk):
        d2 = ((lat_o[s:s + chunk, None, :] - lat_h[None, :, :]) ** 2).sum(-1)
        if ((d2 <= touch_m * touch_m) & (underside[None, :] < top[s:s + chunk, None] + gap_m)).any():
            return True
    return False


def free_objects(reading: SceneReading, hand: np.ndarray, depth: np.ndarray, intr: Intrinsics, *,
                 clearance_m: float) -> np.ndarray:
    """Step 4: H×W bool, the object pixels off every touching surface whose point lies further than
    ``clearance_m`` from every hand point (3D)."""
    free = reading.objects & ~reading.touching
    if not hand.any() or clearance_m <= 0:
        return free
    valid = _valid(depth)
    near, hand_near = _near_pixels(free & valid, hand & valid, _search_radius_px(clearance_m, depth, intr))
    close = _pairs_within(reading.points[near], reading.points[hand_near], clearance_m)
    out = free.copy()
    out[tuple(np.argwhere(near)[close].T)] = False
    return out


def beyond_view_points(points: np.ndarray, hand: np.ndarray, intr: Intrinsics, beyond_m: float,
                       step_px: int = 2) -> np.ndarray:
    """``(N, 3)`` points of a hand that goes on past the edge of the view: from each hand pixel on the image's
    border, every ``step_px`` pixels outward (off the image) for ``beyond_m`` metres, at that pixel's depth.
    The camera cannot see what lies past its edge, so a grasp beside a hand that leaves the view is checked
    against this continuation (empty when ``beyond_m`` is 0 or the hand keeps off the border)."""
    if beyond_m <= 0:
        return np.zeros((0, 3))
    h, w = hand.shape
    z = points[..., 2]
    out = []
    # (border pixels, outward step in (row, col)) for the top, bottom, left and right edges
    for rows, cols, dr, dc in ((0, slice(None), -1, 0), (h - 1, slice(None), 1, 0),
                               (slice(None), 0, 0, -1), (slice(None), w - 1, 0, 1)):
        edge = np.zeros((h, w), dtype=bool)
        edge[rows, cols] = True
        r, c = np.nonzero(edge & hand & np.isfinite(z))
        if not len(r):
            continue
        depth = z[r, c]
        f = intr.fy if dr else intr.fx
        reach = np.ceil(beyond_m * f / depth).astype(int)   # pixels that span beyond_m at each depth
        for k in range(step_px, int(reach.max()) + 1, step_px):
            keep = k <= reach
            u, v = c[keep] + dc * k, r[keep] + dr * k
            d = depth[keep]
            out.append(np.stack([(u - intr.cx) / intr.fx * d, (v - intr.cy) / intr.fy * d, d], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 3))


def scene_points(points: np.ndarray, hand: np.ndarray | None, *, stride: int = 2, intr: Intrinsics | None = None,
                 beyond_m: float = 0.0) -> Scene3D:
    """Step 5: the hand's points (every valid pixel of ``hand``, with :func:`beyond_view_points` when
    ``beyond_m`` > 0) and every ``stride``-th other valid point."""
    valid = np.isfinite(points).all(axis=-1)
    in_hand = np.zeros(points.shape[:2], dtype=bool) if hand is None else hand.astype(bool)
    sub = np.zeros(points.shape[:2], dtype=bool)
    sub[::stride, ::stride] = True
    hand_points = points[valid & in_hand]
    if beyond_m > 0 and intr is not None and in_hand.any():
        hand_points = np.concatenate([hand_points, beyond_view_points(points, in_hand, intr, beyond_m)])
    return Scene3D(hand_points, points[valid & ~in_hand & sub], points)


def read_scene(depth: np.ndarray, hand: np.ndarray | None, intr: Intrinsics, *, plane: bool = False,
               free: bool = False, points3d: bool = False, object_height_m: float = 0.005,
               touch_m: float = 0.012, gap_m: float = 0.010, clearance_m: float = 0.010,
               beyond_view_m: float = 0.0) -> SceneReading:
    """Steps 1-5 as far as asked: ``plane`` (1-2 need it), ``free`` (1-4: the recommended methods' free objects),
    ``points3d`` (5). Raises :class:`TabletopError` when a step needs a table plane the frame has none of."""
    depth = np.asarray(depth, dtype=np.float32)
    hand = None if hand is None else np.asarray(hand, dtype=bool)
    reading = SceneReading(points=deproject(depth, intr))
    if plane or free:
        p = table_plane(depth, hand, intr)
        height = height_above_plane(depth, intr, p)
        reading = SceneReading(reading.points, p, height, object_pixels(height, hand, object_height_m))
    if free:
        h = np.zeros(depth.shape, dtype=bool) if hand is None else hand
        touching = touching_objects(reading, h, depth, intr, touch_m=touch_m, gap_m=gap_m) if h.any() else \
            np.zeros(depth.shape, dtype=bool)
        reading = replace(reading, touching=touching)
        reading = replace(reading, free=free_objects(reading, h, depth, intr, clearance_m=clearance_m))
    if points3d or free:
        reading = replace(reading, scene=scene_points(reading.points, hand, intr=intr, beyond_m=beyond_view_m))
    return reading
