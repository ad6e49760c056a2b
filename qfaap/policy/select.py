"""Choosing a grasp the gripper can make without touching the hand: 3D-checked candidates, best quality first.

Two searches share the 3D check (:mod:`qfaap.policy.gripper`):

* :func:`first_clear` takes given candidates (the top-K peaks of a method's map, ``clearance_mm`` on any
  method) and keeps the first whose gripper clears the hand;
* :func:`search_map` (the ``recommended`` methods) searches the whole quality map: every pixel of a free
  object (``allowed``: standing off the table, not touching the hand, not within the clearance of it),
  best quality first, in batches, until one clears the hand and the scene; with none there is no grasp,
  never a grasp of the bare table.

A candidate's gripper pose is the policy's own (Eq. 15 and 17): the surface depth at the centre, the grasp
depth beyond it along the optical axis, the commanded opening from the seen width.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..sim.camera import Intrinsics
from .gripper import hand_hits, scene_shares
from .tabletop import deproject

#: candidates checked per batch of the whole-map search (the check is vectorised over a batch)
BATCH = 256


@dataclass(frozen=True)
class Scene3D:
    """A frame's points for the check: the hand's seen surface and the rest (objects, table), camera frame (m)."""

    hand: np.ndarray      # (N, 3)
    other: np.ndarray     # (M, 3), subsampled
    points: np.ndarray    # H×W×3 (nan where the depth is invalid)


@dataclass(frozen=True)
class Choice:
    """A search's outcome: the chosen candidate (None: none cleared) and why the others failed."""

    index: int | None
    checked: int
    rejected_hand: int
    rejected_scene: int


def scene_points(depth: np.ndarray, hand: np.ndarray | None, intr: Intrinsics, *, stride: int = 2) -> Scene3D:
    """The frame back-projected: the hand's points (every valid pixel of ``hand``) and every ``stride``-th other."""
    pts = deproject(depth, intr)
    valid = np.isfinite(pts).all(axis=-1)
    in_hand = np.zeros(depth.shape, dtype=bool) if hand is None else hand.astype(bool)
    sub = np.zeros(depth.shape, dtype=bool)
    sub[::stride, ::stride] = True
    return Scene3D(pts[valid & in_hand], pts[valid & ~in_hand & sub], pts)


def geometry(grasps: np.ndarray, intr: Intrinsics, grasp_depth: float, stroke: Callable[[np.ndarray], np.ndarray],
             depth_at: Callable[[int, int], float | None], T_base_cam: np.ndarray | None = None,
             min_tcp_height: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(tcp (K, 3) m, opening (K,) mm, ok (K,))`` of image grasps ``[x, y, angle, opening_px, ...]``.

    ``depth_at(row, col)`` gives the surface depth at a centre (None: no valid depth there, ``ok`` False); the
    TCP lies ``grasp_depth`` beyond that surface point along the optical axis and, as the robot is sent it, no
    lower than ``min_tcp_height`` in the base frame (``T_base_cam``); ``stroke`` maps the seen width (m) to the
    commanded opening (m).
    """
    k = len(grasps)
    tcp, opening, ok = np.zeros((k, 3)), np.zeros(k), np.zeros(k, dtype=bool)
    for i, (x, y, _, width_px) in enumerate(grasps[:, :4]):
        z = depth_at(int(round(y)), int(round(x)))
        if z is None:
            continue
        tcp[i] = [(x - intr.cx) / intr.fx * z, (y - intr.cy) / intr.fy * z, z + grasp_depth]
        opening[i] = 1000.0 * float(stroke(np.asarray(width_px * z / intr.fx)))
        ok[i] = True
    if T_base_cam is not None and min_tcp_height is not None and k:
        T = np.asarray(T_base_cam, dtype=np.float64)
        base = tcp @ T[:3, :3].T + T[:3, 3]
        base[:, 2] = np.maximum(base[:, 2], min_tcp_height)
        tcp = (base - T[:3, 3]) @ T[:3, :3]
    return tcp, opening, ok


#: hand-clear candidates whose scene check runs together (most searches end in the first group)
SCENE_GROUP = 16


def first_clear(grasps: np.ndarray, tcp: np.ndarray, opening_mm: np.ndarray, ok: np.ndarray, scene: Scene3D, *,
                clearance_mm: float, scene_share: float | None = None) -> Choice:
    """The first of the given candidates (best first, ``ok``: posed) whose gripper clears the hand (zero tolerance,
    grown by ``clearance_mm``) and, unless ``scene_share`` is None, has at most that share of the points under
    its fingers inside them. The hand check runs on all candidates at once, the scene check in small groups
    of the hand-clear ones, in order, until one passes."""
    angle = grasps[:, 2]
    hand_ok = ok & (hand_hits(scene.hand, tcp, angle, opening_mm, clearance_mm) == 0)
    order = np.flatnonzero(hand_ok)
    pick, scene_bad = None, np.zeros(len(grasps), dtype=bool)
    if scene_share is None:
        pick = int(order[0]) if order.size else None
    for start in range(0, len(order) if scene_share is not None else 0, SCENE_GROUP):
        group = order[start:start + SCENE_GROUP]
        shares = scene_shares(scene.other, tcp[group], angle[group], opening_mm[group])
        scene_bad[group] = shares > scene_share
        good = group[shares <= scene_share]
        if good.size:
            pick = int(good[0])
            break
    upto = len(grasps) if pick is None else pick
    return Choice(pick, upto + (pick is not None), int((ok & ~hand_ok)[:upto].sum()), int(scene_bad[:upto].sum()))


def ranked_pixels(q_pick: np.ndarray, allowed: np.ndarray, min_quality: float, limit: int) -> np.ndarray:
    """``(n, 2)`` (row, col) of the allowed pixels above ``min_quality``, best quality first, at most ``limit``."""
    score = np.where(allowed & np.isfinite(q_pick) & (q_pick > min_quality), q_pick, -np.inf)
    flat = score.ravel()
    n = int(np.isfinite(flat).sum())
    order = np.argsort(-flat, kind="stable")[:min(n, limit)]
    return np.stack(np.unravel_index(order, q_pick.shape), axis=1)


def search_map(pixels: np.ndarray, grasp_at: Callable[[np.ndarray], np.ndarray],
               pose: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]], scene: Scene3D, *,
               clearance_mm: float, scene_share: float) -> tuple[np.ndarray | None, Choice]:
    """The best ranked pixel whose grasp clears hand and scene: ``(grasp or None, Choice)``.

    ``grasp_at(pixels)`` reads the grasps ``(n, 6)`` at the pixels from the method's maps, ``pose(grasps)``
    gives their :func:`geometry`. Batches of :data:`BATCH` are checked in quality order.
    """
    checked = rej_hand = rej_scene = 0
    for start in range(0, len(pixels), BATCH):
        grasps = grasp_at(pixels[start:start + BATCH])
        tcp, opening, ok = pose(grasps)
        c = first_clear(grasps, tcp, opening, ok, scene, clearance_mm=clearance_mm, scene_share=scene_share)
        checked += c.checked
        rej_hand += c.rejected_hand
        rej_scene += c.rejected_scene
        if c.index is not None:
            return grasps[c.index], Choice(start + c.index, checked, rej_hand, rej_scene)
    return None, Choice(None, checked, rej_hand, rej_scene)
