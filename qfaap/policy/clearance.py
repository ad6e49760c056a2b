"""Gripper clearance: the xArm finger pads of image grasps, and how far they stay from the hand.

A planar grasp ``[x, y, angle, opening, ...]`` (qfaap.grasp's conventions) is
executed with the fingers opened to a stroke ``s`` (the policy's Eq. 17).
While the gripper descends and closes, each finger covers, along the closing
direction, the band from where it meets the object (half the seen width
``w``) out to the back of the finger at the open stroke (``s / 2`` plus the
finger's depth), and the finger's width across it. These two rectangles are
the *finger pads* here; a grasp is unsafe when the hand comes within the
clearance of either one.

The geometry is done in metres on the plane parallel to the image at the
grasp's depth ``z``: a pixel ``(u, v)`` lies at ``((u - cx) z / fx, (v - cy)
z / fy)`` there (Eq. 15), so the pads are true rectangles and the clearance is
in millimetres whatever the focal lengths. Hand pixels count by their centres.
Numpy in, numpy out; nothing prints.
"""

from __future__ import annotations

import numpy as np

from ..sim.camera import Intrinsics

__all__ = ["FINGER_WIDTH", "FINGER_DEPTH", "pad_extent", "pad_corners_px", "pad_hand_distance"]

# The xArm gripper's fingertip, measured on the finger mesh that qfaap.sim.robot mounts
# (pybullet_data xarm/xarm_gripper/meshes/left_finger.STL; the finger joint turns about the mesh x
# axis, so the finger closes along mesh y). The lowest 20 mm of the mesh (the part that reaches
# beside an object) spans 32.0 mm along x and 14.0 mm along y (tests/test_clearance.py re-measures it).
FINGER_WIDTH = 0.032    # m, across the closing direction
FINGER_DEPTH = 0.014    # m, along the closing direction (the finger's thickness)


def pad_extent(width_m, stroke_m, finger_depth: float = FINGER_DEPTH) -> tuple[np.ndarray, np.ndarray]:
    """``(inner, outer)`` distances (m) from the grasp centre of each pad along the closing direction.

    ``inner`` is where the finger meets the object (half the seen width, at
    most half the stroke); ``outer`` the finger's back at the open stroke.
    """
    s = np.asarray(stroke_m, dtype=np.float64)
    inner = np.minimum(np.asarray(width_m, dtype=np.float64), s) / 2.0
    return inner, s / 2.0 + float(finger_depth)


def _directions(angle: np.ndarray, z: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Unit closing direction ``d`` and across direction ``n`` on the metric plane (K x 2 each)."""
    # a pixel step (cos a, -sin a) is (cos a z/fx, -sin a z/fy) in metres
    d = np.stack([np.cos(angle) * z / intr.fx, -np.sin(angle) * z / intr.fy], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    n = np.stack([-d[:, 1], d[:, 0]], axis=-1)
    return d, n


def pad_corners_px(grasps, inner, outer, z, intr: Intrinsics, finger_width: float = FINGER_WIDTH) -> np.ndarray:
    """Pixel corners ``(K, 2, 4, 2)`` (x, y) of both pads of ``K`` grasps (for pictures and tests)."""
    g = np.atleast_2d(np.asarray(grasps, dtype=np.float64))
    z = np.broadcast_to(np.asarray(z, dtype=np.float64), (len(g),))
    inner = np.broadcast_to(np.asarray(inner, dtype=np.float64), (len(g),))
    outer = np.broadcast_to(np.asarray(outer, dtype=np.float64), (len(g),))
    d, n = _directions(g[:, 2], z, intr)
    half = finger_width / 2.0
    out = np.zeros((len(g), 2, 4, 2))
    for p, sgn in enumerate((1.0, -1.0)):
        for c, (s, t) in enumerate(((inner, -half), (outer, -half), (outer, half), (inner, half))):
            m = sgn * s[:, None] * d + t * n                       # metres from the grasp centre
            out[:, p, c, 0] = g[:, 0] + m[:, 0] * intr.fx / z
            out[:, p, c, 1] = g[:, 1] + m[:, 1] * intr.fy / z
    return out


def pad_hand_distance(grasps, inner, outer, z, intr: Intrinsics, hand: np.ndarray,
                      finger_width: float = FINGER_WIDTH) -> np.ndarray:
    """Smallest distance (m) from a hand pixel to either pad of each of ``K`` grasps; ``inf`` without a hand.

    ``grasps`` is ``(K, >=3)`` ``[x, y, angle, ...]``; ``inner`` / ``outer``
    (:func:`pad_extent`) and ``z`` (the depth that scales each grasp) are
    per grasp; ``hand`` an H x W boolean mask. 0 means a hand pixel lies on a
    pad; a grasp clears the hand by ``X`` m when the result exceeds ``X``.
    """
    g = np.atleast_2d(np.asarray(grasps, dtype=np.float64))
    k = len(g)
    rows, cols = np.nonzero(np.asarray(hand, dtype=bool))
    if k == 0 or rows.size == 0:
        return np.full(k, np.inf)
    z = np.broadcast_to(np.asarray(z, dtype=np.float64), (k,))
    inner = np.broadcast_to(np.asarray(inner, dtype=np.float64), (k,))
    outer = np.broadcast_to(np.asarray(outer, dtype=np.float64), (k,))
    d, n = _directions(g[:, 2], z, intr)
    # hand pixels in metres from each grasp centre, on that grasp's plane (K x N)
    dx = (cols[None, :] - g[:, 0:1]) * (z / intr.fx)[:, None]
    dy = (rows[None, :] - g[:, 1:2]) * (z / intr.fy)[:, None]
    s = np.abs(dx * d[:, 0:1] + dy * d[:, 1:2])     # along the closing direction; both pads by symmetry
    t = np.abs(dx * n[:, 0:1] + dy * n[:, 1:2])     # across it
    ds = np.maximum(np.maximum(inner[:, None] - s, s - outer[:, None]), 0.0)
    dt = np.maximum(t - finger_width / 2.0, 0.0)
    return np.hypot(ds, dt).min(axis=1)
