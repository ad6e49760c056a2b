"""Choosing a grasp the gripper can make without touching the hand: 3D-checked candidates, best quality first.

Two searches share the 3D check (:mod:`qfaap.policy.gripper`):

* :func:`first_clear` takes given candidates (the top-K peaks of a method's map, ``clearance_mm`` on any
  method) and keeps the first whose gripper clears the hand;
* :func:`search_map` (the ``recommended`` methods) searches the whole quality map: every pixel of a free
  object (``allowed``: standing off the table, not touching the hand, not within the clearance of it),
  best quality first, in batches, until one clears the hand and the scene; with none there is no grasp,
  never a grasp of the bare table.

A candidate's pose is the one the robot is sent (:mod:`qfaap.policy.pose`, Eq. 15-17): the surface depth at
the centre, the grasp depth beyond it along the tool axis, the folded yaw, the commanded opening from the
seen width; where only the pose turned half a turn about the tool axis keeps the wrist camera off the hand,
that one is taken (the robot is then sent yaw + pi).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .gripper import hand_hits, scene_shares
from .pose import GraspPoses
from .reading import Scene3D

#: candidates checked per batch of the whole-map search (the check is vectorised over a batch)
BATCH = 256


@dataclass(frozen=True)
class Choice:
    """A search's outcome: the chosen candidate (None: none cleared) and why the others failed."""

    index: int | None
    checked: int
    rejected_hand: int
    rejected_scene: int
    turned: bool = False     # the chosen grasp is taken with the gripper turned half a turn (GraspPoses.turned)


#: hand-clear candidates whose scene check runs together (most searches end in the first group)
SCENE_GROUP = 16


def hand_clear(poses: GraspPoses, scene: Scene3D, clearance_mm: float, *, turn: bool = True
               ) -> tuple[np.ndarray, np.ndarray]:
    """``(clear (K,), turned (K,))``: which posed candidates' robot end clears the hand by ``clearance_mm``, and of
    those which only when turned half a turn about the tool axis (``turn``: the wrist camera then rides on the
    other side of the grasp; the fingers are symmetric)."""
    clear = poses.ok & (hand_hits(scene.hand, poses.tcp, poses.axes, poses.opening_mm, clearance_mm) == 0)
    turned = np.zeros(len(poses), dtype=bool)
    retry = np.flatnonzero(poses.ok & ~clear) if turn else np.zeros(0, dtype=np.int64)
    if retry.size:
        other = poses.turned().take(retry)
        ok_turned = hand_hits(scene.hand, other.tcp, other.axes, other.opening_mm, clearance_mm) == 0
        clear[retry[ok_turned]] = True
        turned[retry[ok_turned]] = True
    return clear, turned


def first_clear(poses: GraspPoses, scene: Scene3D, *, clearance_mm: float, scene_share: float | None = None,
                turn: bool = True) -> Choice:
    """The first of the given candidates' poses (best first) whose robot end clears the hand (zero tolerance,
    grown by ``clearance_mm``; turned if only that clears, see :func:`hand_clear`) and, unless ``scene_share``
    is None, has at most that share of the points under its fingers inside them. The hand check runs on all
    candidates at once, the scene check in small groups of the hand-clear ones, in order, until one passes."""
    clear, turned = hand_clear(poses, scene, clearance_mm, turn=turn)
    order = np.flatnonzero(clear)
    pick, scene_bad = None, np.zeros(len(poses), dtype=bool)
    if scene_share is None:
        pick = int(order[0]) if order.size else None
    for start in range(0, len(order) if scene_share is not None else 0, SCENE_GROUP):
        group = order[start:start + SCENE_GROUP]
        axes = np.where(turned[group, None, None], poses.turned().axes[group], poses.axes[group])
        shares = scene_shares(scene.other, poses.tcp[group], axes, poses.opening_mm[group])
        scene_bad[group] = shares > scene_share
        good = group[shares <= scene_share]
        if good.size:
            pick = int(good[0])
            break
    upto = len(poses) if pick is None else pick
    return Choice(pick, upto + (pick is not None), int((poses.ok & ~clear)[:upto].sum()), int(scene_bad[:upto].sum()),
                  bool(pick is not None and turned[pick]))


def ranked_pixels(q_pick: np.ndarray, allowed: np.ndarray, min_quality: float, limit: int) -> np.ndarray:
    """``(n, 2)`` (row, col) of the allowed pixels above ``min_quality``, best quality first, at most ``limit``
    (0: all)."""
    score = np.where(allowed & np.isfinite(q_pick) & (q_pick > min_quality), q_pick, -np.inf)
    flat = score.ravel()
    n = int(np.isfinite(flat).sum())
    order = np.argsort(-flat, kind="stable")[:min(n, limit) if limit > 0 else n]
    return np.stack(np.unravel_index(order, q_pick.shape), axis=1)


def search_map(pixels: np.ndarray, grasp_at: Callable[[np.ndarray], np.ndarray],
               pose: Callable[[np.ndarray], GraspPoses], scene: Scene3D, *, clearance_mm: float, scene_share: float,
               turn: bool = True) -> tuple[np.ndarray | None, Choice]:
    """The best ranked pixel whose grasp clears hand and scene: ``(grasp or None, Choice)``.

    ``grasp_at(pixels)`` reads the grasps ``(n, 6)`` at the pixels from the method's maps, ``pose(grasps)``
    gives their :class:`~qfaap.policy.pose.GraspPoses`. Batches of :data:`BATCH` are checked in quality order.
    """
    checked = rej_hand = rej_scene = 0
    for start in range(0, len(pixels), BATCH):
        grasps = grasp_at(pixels[start:start + BATCH])
        c = first_clear(pose(grasps), scene, clearance_mm=clearance_mm, scene_share=scene_share, turn=turn)
        checked += c.checked
        rej_hand += c.rejected_hand
        rej_scene += c.rejected_scene
        if c.index is not None:
            return grasps[c.index], Choice(start + c.index, checked, rej_hand, rej_scene, c.turned)
    return None, Choice(None, checked, rej_hand, rej_scene)
