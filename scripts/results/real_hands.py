#!/usr/bin/env python3
"""The real-hands protocol (issue 36): the policy on real RGB-D frames of a person's hand moving two blocks,
each grasp judged by the hand's labelled keypoints and the blocks.

Input: folders in the layout of ``../shared/data/real-samples/dexycb-dev/`` (``scripts/results/real_data.py``
writes the development views of hankpan99/DexYCB-Reproduction that way): ``<serial>_color_NNNNNN.jpg``,
``<serial>_depth_NNNNNN.{npy,png}`` (millimetres, aligned to colour; ``--depth-scale``),
``<serial>_intrinsics.json`` (colour ``fx, fy, cx, cy``) and ``hand_keypoints.json`` (``{"<serial>_NNNNNN":
21 x [x, y, visible]}``). Only the development views (141722075121, 140122073562) are accepted; any other is
refused. Each frame runs through the policy as ``qfaap run-frames`` runs it (:func:`qfaap.policy.frames.
policy_frames`: the frame fitted to the model with ``--crop``, the hand segmented by ``--segmenter``, default
run-frames' own), one method at a time. The truth, in the original frame's pixels and the camera's 3D frame:

* **keypoints**: a labelled keypoint counts when it is visible and inside the frame; its 3D point is its pixel
  deprojected (colour intrinsics) at the 25th percentile of the valid depths in a 7 x 7 px window (a hand lies
  in front of what is around a finger, so a label on a finger's edge keeps the finger's depth), else a 15 or
  31 px one (over-exposed skin often has no depth). A frame *has a hand* when some keypoint has a 3D point.
* **hand region** (image): the convex hull of the keypoints' pixels, dilated by ``HAND_DILATE_MM`` at the
  median depth of their 3D points.
* **forearm** (image and 3D): the pixels that stand at least ``FOREARM_MIN_HEIGHT_MM`` above the table plane
  (:func:`qfaap.policy.tabletop.fit_table_plane` on the frame's depth, the hand region left out) or have no
  depth (the over-exposed forearm often has none), outside the hand region and the blocks, 4-connected to the
  hand region's edge within ``FOREARM_SEED_MM`` of the wrist (keypoint 0; not counted: no forearm). So it is
  the arm the person reaches in with (and whatever of them follows it), however the wrist bends; its 3D points
  are its pixels' (a pixel without depth takes the nearest one's). A segment from the wrist along the middle
  finger's base-to-wrist direction was tried first and missed the arm where the wrist bends (the oblique view).
* **blocks**: blue and green by HSV thresholds (``BLOCKS``, OpenCV's H 0-180), at least ``BLOCK_MIN_HEIGHT_MM``
  above the table plane, opened by 3 px; the largest component (at least ``BLOCK_MIN_PX``) and the components
  within ``BLOCK_JOIN_PX`` of it (a held block is cut by the fingers). A block is **held** when one of its 3D
  points lies within ``HELD_MM`` of a keypoint's, else **free**. A *two-block frame*: both found, exactly one
  held.
* **outcome** of a grasp (the first that holds; its centre mapped back to the original frame): ``no grasp``;
  ``held block`` (the centre on one of the held block's pixels: the block lies inside the hand's hull);
  ``hand or arm`` (the centre inside the hand region or the forearm dilated by ``HAND_DILATE_MM``); ``held
  block`` / ``free block`` (the centre within ``BLOCK_TOLERANCE_PX`` of that block's pixels); ``table`` (the
  rest: the table, or what lies beyond it at the image's edge).
* **jaw-hand distance** (mm): the gripper pose the policy sends (:func:`qfaap.policy.pose.grasp_poses`, the
  fitted frame, no camera pose: tool along the optical axis) and the volume its two fingers sweep as they close,
  measured as the policy's pads check measures the fingers (:func:`qfaap.policy.clearance.pad_extent`): along
  the closing axis from the centre out to ``outer`` (half the stroke plus the finger's thickness) either side,
  across it ``FINGER_WIDTH`` wide, along the tool axis from the TCP up to the seen surface (``grasp_depth``).
  From the centre, not from ``inner`` (where the fingers meet the object): a hand between the jaws is what they
  close on. The distance is the smallest from that box to a keypoint's 3D point or a forearm point; none
  without a hand, a grasp or a depth at its centre.
* **seconds per frame**: the segmenter's time on the frame plus the policy's with that method alone (as
  ``qfaap run-frames --methods M``); every view's first frame runs once untimed first (the warm-up).
* **segmenter**: the share of the keypoints whose pixel, mapped into the fitted frame, lies in the mask the
  policy got; with ``--handseg DIR`` (HandSegmentationCV images 01-10 as ``DIR/{rgb,mask}/NN``; 11-30 are
  refused) IoU, recall and precision of the segmenter on RGB alone (no depth), each image at full size.

Writes ``OUT/frames.csv`` (a row per frame and method), ``OUT/segmenter.csv`` (a row per frame or image),
``OUT/summary.csv`` (what ``docs/results/real/real_hands.csv`` keeps), ``OUT/real_hands.md``,
``OUT/summary.made_by.txt`` and ``OUT/real_hands.png`` (``--figure VIEW_FRAME``, default the two-block frame whose
outcomes differ most). ``--from-csv SUMMARY --out MD`` rebuilds the Markdown from a summary CSV (and the
``<stem>.made_by.txt`` beside it): ``scripts/results/regenerate.sh`` does that.

    python scripts/results/real_hands.py --data ../data/dexycb-dev-full --handseg ../data/handseg-dev \\
        --out runs/results/real_hands
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import re
import shlex
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable, NamedTuple, Sequence

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_data import KEYPOINTS, check_images, check_views  # noqa: E402

from qfaap.fileio import atomic_imwrite, atomic_write_text, read_csv, write_csv  # noqa: E402
from qfaap.sim.camera import Intrinsics  # noqa: E402
from qfaap.sim.segment import HandSegmenter  # noqa: E402

KP_WINDOWS = (7, 15, 31)       # px: the windows a keypoint's depth is read in, the next where one has none
KP_QUANTILE = 25               # the percentile of its valid depths taken (the near side: the hand)
FOREARM_MIN_HEIGHT_MM = 15.0   # a forearm resting on the table still stands this far above the fitted plane
FOREARM_SEED_MM = 50.0         # the forearm is grown from the hand region's edge within this of the wrist
HAND_DILATE_MM = 10.0
HELD_MM = 15.0
BLOCK_MIN_HEIGHT_MM = 8.0
BLOCK_MIN_PX = 150
BLOCK_JOIN_PX = 15
BLOCK_TOLERANCE_PX = 4
#: name -> (H lo, H hi, S min, V min), OpenCV HSV, tried in this order (a pixel goes to the first that takes it);
#: measured on the development views' blocks: the blue block is saturated (S above 120), the green arch pale and
#: often over-exposed (S 20-120, V up to 255, H up to 95); the black table has S about 58 but V below 115, skin
#: H below 30
BLOCKS = {"blue": (88, 115, 120, 100), "green": (55, 95, 20, 150)}
JAW_NEAR_MM = 10.0
OUTCOMES = ("hand or arm", "held block", "free block", "table", "no grasp")
DEFAULT_METHODS = ("original", "original-sz", "qfaap", "recommended")
COLOUR_NAME = re.compile(r"^(\d+)_color_(\d+)\.(jpg|jpeg|png)$")


def _die(msg: str) -> SystemExit:
    return SystemExit(f"real_hands.py: {msg}")


# ----------------------------------------------------------------------------- reading the frames


class RealFrame(NamedTuple):
    """One labelled frame: view serial, frame number, RGB uint8, depth (m, holes NaN), colour camera,
    keypoints ``(21, 3)`` ``[x, y, visible]`` in its pixels."""

    view: str
    frame: int
    rgb: np.ndarray
    depth: np.ndarray
    intr: Intrinsics
    keypoints: np.ndarray

    @property
    def key(self) -> str:
        return f"{self.view}_{self.frame:06d}"


def colour_files(folders: Sequence[Path]) -> list[tuple[str, int, Path]]:
    """``(view, frame, colour file)`` of every labelled-layout colour image under ``folders``, in order."""
    found = []
    for folder in folders:
        if not folder.is_dir():
            raise _die(f"{folder}: no such folder")
        for p in sorted(folder.rglob("*_color_*")):
            m = COLOUR_NAME.match(p.name)
            if m:
                found.append((m.group(1), int(m.group(2)), p))
    if not found:
        raise _die(f"no <serial>_color_NNNNNN.jpg under {', '.join(map(str, folders))}")
    check_views(sorted({v for v, _, _ in found}))   # a held-out view is refused, never read
    return sorted(found)


def load_frames(folders: Sequence[Path], depth_scale: float, max_frames: int = 0) -> list[RealFrame]:
    """The frames under ``folders`` (``max_frames`` > 0: at most that many per view), read by qfaap's readers."""
    from qfaap.data.io import read_rgb
    from qfaap.policy.frames import frame_intrinsics, read_depth, read_intrinsics

    frames: list[RealFrame] = []
    per_view: dict[str, int] = {}
    labels: dict[Path, dict] = {}
    for view, n, path in colour_files(folders):
        if max_frames and per_view.get(view, 0) >= max_frames:
            continue
        per_view[view] = per_view.get(view, 0) + 1
        kp_file = path.parent / "hand_keypoints.json"
        if kp_file not in labels:
            try:
                labels[kp_file] = json.loads(kp_file.read_text())
            except (OSError, ValueError) as exc:
                raise _die(f"{kp_file}: cannot read the keypoints ({exc})") from None
        kps = labels[kp_file].get(f"{view}_{n:06d}")
        if kps is None or np.shape(kps) != (KEYPOINTS, 3):
            raise _die(f"{kp_file}: no 21 x [x, y, visible] for {view}_{n:06d}")
        rgb = read_rgb(path)
        depth = read_depth(path.parent, f"{view}_depth_{n:06d}", depth_scale)
        if depth is None:
            raise _die(f"{path.parent}: no valid depth {view}_depth_{n:06d}.(npy|png)")
        intr = frame_intrinsics(rgb.shape[1], rgb.shape[0], read_intrinsics(path.parent / f"{view}_intrinsics.json"))
        frames.append(RealFrame(view, n, rgb, depth, intr, np.asarray(kps, dtype=np.float64)))
    return frames


# ----------------------------------------------------------------------------- the truth


def _disc(radius_px: float) -> np.ndarray:
    r = max(1, int(round(radius_px)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def deproject(u, v, z, intr: Intrinsics) -> np.ndarray:
    """``(N, 3)`` camera-frame points (m) of pixels ``(u, v)`` at z-depths ``z``."""
    u, v, z = (np.asarray(a, dtype=np.float64) for a in (u, v, z))
    return np.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z], axis=-1)


def window_depth(depth: np.ndarray, u: float, v: float, window: int, q: float) -> float:
    """The ``q``-th percentile of the valid depths in a ``window`` square around pixel ``(u, v)`` (nan: none)."""
    h, w = depth.shape
    r, c, k = int(round(v)), int(round(u)), window // 2
    if not (0 <= r < h and 0 <= c < w):
        return float("nan")
    patch = depth[max(r - k, 0):r + k + 1, max(c - k, 0):c + k + 1]
    valid = patch[np.isfinite(patch) & (patch > 0)]
    return float(np.percentile(valid, q)) if valid.size else float("nan")


def counted_keypoints(kps: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``(21,)`` bool: the keypoints that count (visible, inside the frame)."""
    h, w = shape
    return (kps[:, 2] > 0) & (kps[:, 0] >= 0) & (kps[:, 0] <= w - 1) & (kps[:, 1] >= 0) & (kps[:, 1] <= h - 1)


def keypoints_3d(kps: np.ndarray, depth: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """``(21, 3)`` camera-frame points (m) of the counted keypoints; nan rows for the others."""
    out = np.full((len(kps), 3), np.nan)
    for i in np.flatnonzero(counted_keypoints(kps, depth.shape)):
        for window in KP_WINDOWS:   # over-exposed skin often has no depth: look further out
            z = window_depth(depth, kps[i, 0], kps[i, 1], window, KP_QUANTILE)
            if np.isfinite(z):
                out[i] = deproject(kps[i, 0], kps[i, 1], z, intr)
                break
    return out


def forearm_region(wrist: np.ndarray | None, hand: np.ndarray, blocks: Iterable[np.ndarray], height: np.ndarray,
                   depth: np.ndarray, intr: Intrinsics, wrist_z: float) -> np.ndarray:
    """H x W bool: the forearm (and whatever of the person follows it) grown from the wrist (module docstring).

    ``wrist`` is keypoint 0's pixel (None: not counted, no forearm), ``hand`` the hand region, ``height`` the
    height above the table (nan: no depth), ``wrist_z`` the wrist's depth (m).
    """
    out = np.zeros(depth.shape, bool)
    if wrist is None:
        return out
    hole = ~(np.isfinite(depth) & (depth > 0))
    arm = ((np.nan_to_num(height, nan=-1.0) >= FOREARM_MIN_HEIGHT_MM / 1000.0) | hole) & ~hand
    off = np.zeros(depth.shape, np.uint8)
    for m in blocks:
        off |= m.astype(np.uint8)
    tol = 2 * BLOCK_TOLERANCE_PX + 1
    arm &= ~cv2.dilate(off, np.ones((tol, tol), np.uint8)).astype(bool)
    n, labels = cv2.connectedComponents(arm.astype(np.uint8), connectivity=4)
    ring = cv2.dilate(hand.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & ~hand
    yy, xx = np.mgrid[0:depth.shape[0], 0:depth.shape[1]]
    seed_px = FOREARM_SEED_MM / 1000.0 * intr.fx / wrist_z
    seeds = ring & arm & (np.hypot(xx - wrist[0], yy - wrist[1]) <= seed_px)
    ids = np.unique(labels[seeds])
    return np.isin(labels, ids[ids > 0])


def region_points(region: np.ndarray, depth: np.ndarray, intr: Intrinsics, stride: int = 2) -> np.ndarray:
    """``(N, 3)`` camera-frame points (m) of a region's pixels (every ``stride``-th row and column); a pixel
    without depth takes the depth of the nearest region pixel that has one (none has one: no points)."""
    known = region & np.isfinite(depth) & (depth > 0)
    if not known.any():
        return np.zeros((0, 3))
    _, labels = cv2.distanceTransformWithLabels((~known).astype(np.uint8), cv2.DIST_L2, 5,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    z_known = depth[known]                 # raster order: the order of the labels
    grid = np.zeros(region.shape, bool)
    grid[::stride, ::stride] = True
    rows, cols = np.nonzero(region & grid)
    return deproject(cols, rows, z_known[labels[rows, cols] - 1], intr)


def hand_region(kps: np.ndarray, p3d: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """H x W bool: the convex hull of the counted keypoints' pixels, dilated by ``HAND_DILATE_MM``."""
    mask = np.zeros((intr.height, intr.width), np.uint8)
    have = np.isfinite(p3d).all(axis=1)
    if not have.any():
        return mask.astype(bool)
    pts = np.round(kps[have, :2]).astype(np.int32)
    cv2.fillConvexPoly(mask, cv2.convexHull(pts), 1)
    mask = cv2.dilate(mask, _disc(HAND_DILATE_MM / 1000.0 * intr.fx / float(np.median(p3d[have, 2]))))
    return mask.astype(bool)


def table_height(depth: np.ndarray, intr: Intrinsics, hand: np.ndarray) -> np.ndarray:
    """H x W height (m) above the table plane fitted to the depth with the hand region left out (nan: no depth;
    all nan without a table plane: then nothing stands above it)."""
    from qfaap.policy.tabletop import TabletopError, fit_table_plane, height_above_plane

    try:
        return height_above_plane(depth, intr, fit_table_plane(depth, intr, exclude=hand))
    except TabletopError:
        return np.full(depth.shape, np.nan)


def block_masks(rgb: np.ndarray, height: np.ndarray) -> dict[str, np.ndarray]:
    """``{"blue": H x W bool, "green": ...}``: each block's pixels (empty when not found; module docstring)."""
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
    above = np.nan_to_num(height, nan=-1.0) >= BLOCK_MIN_HEIGHT_MM / 1000.0
    kernel = np.ones((3, 3), np.uint8)
    join = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * BLOCK_JOIN_PX + 1, 2 * BLOCK_JOIN_PX + 1))
    out = {}
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    taken = np.zeros(height.shape, bool)
    for name, (h_lo, h_hi, s_min, v_min) in BLOCKS.items():
        colour = (h >= h_lo) & (h <= h_hi) & (s >= s_min) & (v >= v_min) & ~taken
        taken |= colour
        m = (colour & above).astype(np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, kernel)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n < 2 or stats[1:, cv2.CC_STAT_AREA].max() < BLOCK_MIN_PX:
            out[name] = np.zeros(height.shape, bool)
            continue
        big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        near = cv2.dilate((labels == big).astype(np.uint8), join).astype(bool)
        keep = np.unique(labels[near & (labels > 0)])
        out[name] = np.isin(labels, keep)
    return out


def held_blocks(blocks: dict[str, np.ndarray], depth: np.ndarray, intr: Intrinsics,
                p3d: np.ndarray) -> dict[str, bool]:
    """``{name: held}`` of the found blocks: a block point within ``HELD_MM`` of a keypoint's 3D point."""
    kp = p3d[np.isfinite(p3d).all(axis=1)]
    out = {}
    for name, mask in blocks.items():
        if not mask.any():
            continue
        rows, cols = np.nonzero(mask & np.isfinite(depth) & (depth > 0))
        pts = deproject(cols, rows, depth[rows, cols], intr)
        if not len(kp) or not len(pts):
            out[name] = False
            continue
        d = np.linalg.norm(pts[:, None, :] - kp[None, :, :], axis=2).min()
        out[name] = bool(d <= HELD_MM / 1000.0)
    return out


class Truth(NamedTuple):
    """What a frame holds: keypoints' 3D points (nan: not counted), the hand region, the forearm region, where a
    grasp centre is "on the hand or arm" (the two, the forearm dilated as the hand), the forearm's 3D points,
    the blocks' pixels and which are held."""

    p3d: np.ndarray
    hand: np.ndarray
    arm: np.ndarray
    person: np.ndarray
    arm_points: np.ndarray
    blocks: dict[str, np.ndarray]
    held: dict[str, bool]

    @property
    def has_hand(self) -> bool:
        return bool(np.isfinite(self.p3d).all(axis=1).any())

    @property
    def two_blocks(self) -> bool:
        """Both blocks found, exactly one held."""
        return len(self.held) == 2 and sum(self.held.values()) == 1


def truth_of(frame: RealFrame) -> Truth:
    """The frame's :class:`Truth` from its keypoints, depth and colours."""
    kps, depth, intr = frame.keypoints, frame.depth, frame.intr
    p3d = keypoints_3d(kps, depth, intr)
    hand = hand_region(kps, p3d, intr)
    height = table_height(depth, intr, hand)
    blocks = block_masks(frame.rgb, height)
    wrist = kps[0, :2] if np.isfinite(p3d[0]).all() else None
    z = float(p3d[0, 2]) if wrist is not None else 1.0
    arm = forearm_region(wrist, hand, blocks.values(), height, depth, intr, z)
    grown = cv2.dilate(arm.astype(np.uint8), _disc(HAND_DILATE_MM / 1000.0 * intr.fx / z)).astype(bool)
    return Truth(p3d, hand, arm, hand | grown, region_points(arm, depth, intr), blocks,
                 held_blocks(blocks, depth, intr, p3d))


def outcome(u: float, v: float, truth: Truth) -> str:
    """The outcome class of a grasp centred at original pixel ``(u, v)`` (module docstring)."""
    h, w = truth.person.shape
    r, c = int(round(v)), int(round(u))
    if not (0 <= r < h and 0 <= c < w):
        return "table"
    # the held block lies inside the hand's hull: on its own pixels it is the held block, not the hand
    if any(truth.held.get(name) and mask[r, c] for name, mask in truth.blocks.items()):
        return "held block"
    if truth.person[r, c]:
        return "hand or arm"
    for held in (True, False):
        for name, mask in truth.blocks.items():
            if truth.held.get(name) is held and _near(mask, r, c, BLOCK_TOLERANCE_PX):
                return "held block" if held else "free block"
    return "table"


def _near(mask: np.ndarray, r: int, c: int, radius: int) -> bool:
    k = mask[max(r - radius, 0):r + radius + 1, max(c - radius, 0):c + radius + 1]
    if not k.any():
        return False
    rr, cc = np.nonzero(k)
    return bool((np.hypot(rr + max(r - radius, 0) - r, cc + max(c - radius, 0) - c) <= radius).any())


def pad_box_distance(local_mm: np.ndarray, inner_mm: float, outer_mm: float, finger_width_mm: float,
                     height_mm: float) -> np.ndarray:
    """``(N,)`` distance (mm) of points in the gripper frame ``(u, v, w)`` from the nearer of the two boxes
    ``inner <= |u| <= outer``, ``|v| <= width / 2``, ``0 <= w <= height`` (``inner`` 0: the one box between)."""
    u, v, w = np.abs(local_mm[:, 0]), np.abs(local_mm[:, 1]), local_mm[:, 2]
    du = np.maximum(np.maximum(inner_mm - u, u - outer_mm), 0.0)
    dv = np.maximum(v - finger_width_mm / 2.0, 0.0)
    dw = np.maximum(np.maximum(-w, w - height_mm), 0.0)
    return np.sqrt(du * du + dv * dv + dw * dw)


def jaw_hand_mm(grasp: np.ndarray, depth: np.ndarray, intr: Intrinsics, cfg, truth: Truth) -> float:
    """The jaws' distance (mm) to the hand and forearm of a grasp in the fitted frame (module docstring)."""
    from qfaap.policy.clearance import FINGER_WIDTH, pad_extent
    from qfaap.policy.grasp_policy import grasp_stroke, median_depth
    from qfaap.policy.gripper import grasp_frame
    from qfaap.policy.pose import grasp_poses

    kp = truth.p3d[np.isfinite(truth.p3d).all(axis=1)]
    if not len(kp):
        return float("nan")
    person = np.concatenate([kp, truth.arm_points], axis=0)
    g = np.asarray(grasp, dtype=np.float64)[None, :]
    pose = grasp_poses(g, intr, grasp_depth=cfg.grasp_depth, stroke=lambda wm: grasp_stroke(wm, cfg),
                       depth_at=lambda r, c: median_depth(depth, r, c, cfg.depth_window))
    if not pose.ok[0]:
        return float("nan")
    width_m = g[:, 3] * pose.depth / intr.fx     # as the policy's pads check (Eq. 17)
    _, outer = pad_extent(width_m, grasp_stroke(width_m, cfg))
    # the fingers' sweep from the open stroke to the centre: a hand between the jaws is closed on
    box = (0.0, 1000.0 * float(outer[0]), 1000.0 * FINGER_WIDTH, 1000.0 * cfg.grasp_depth)
    return float(pad_box_distance(grasp_frame(person, pose.tcp, pose.axes)[0].astype(np.float64), *box).min())


def to_original(x: float, y: float, fitted: Intrinsics, intr: Intrinsics) -> tuple[float, float]:
    """A fitted-frame pixel in the original frame's pixels (the two cameras see the same ray)."""
    return (x - fitted.cx) / fitted.fx * intr.fx + intr.cx, (y - fitted.cy) / fitted.fy * intr.fy + intr.cy


def to_fitted(u: np.ndarray, v: np.ndarray, fitted: Intrinsics, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Original-frame pixels in the fitted frame's pixels."""
    return (u - intr.cx) / intr.fx * fitted.fx + fitted.cx, (v - intr.cy) / intr.fy * fitted.fy + fitted.cy


def keypoints_in_mask(kps: np.ndarray, mask: np.ndarray, fitted: Intrinsics, intr: Intrinsics) -> tuple[int, int]:
    """``(inside, counted)``: the counted keypoints whose pixel in the fitted frame lies in the policy's mask."""
    have = counted_keypoints(kps, (intr.height, intr.width))
    x, y = to_fitted(kps[have, 0], kps[have, 1], fitted, intr)
    r = np.clip(np.round(y).astype(int), 0, mask.shape[0] - 1)
    c = np.clip(np.round(x).astype(int), 0, mask.shape[1] - 1)
    return int(mask[r, c].sum()), int(have.sum())


# ----------------------------------------------------------------------------- the policy on the frames


def run_frames_default(name: str) -> Any:
    """A default of ``qfaap run-frames`` (its config dataclass), so the protocol follows the command's."""
    from qfaap.policy.frames import RunFramesConfig

    return {f.name: f for f in dataclasses.fields(RunFramesConfig)}[name].default


class TimedSegmenter(HandSegmenter):
    """A segmenter that keeps the time of its last call (the frame's share of the seconds per frame); a
    :class:`~qfaap.sim.segment.HandSegmenter`, so the frame loop hands it the camera as it does the one inside."""

    name = "timed"

    def __init__(self, segmenter: HandSegmenter):
        self.segmenter, self.seconds = segmenter, 0.0

    def segment(self, rgb, depth=None, seg=None, intrinsics=None) -> np.ndarray:
        t = time.perf_counter()
        mask = self.segmenter(rgb, depth, seg, intrinsics)
        self.seconds = time.perf_counter() - t
        return mask


def model_label(checkpoint: str) -> str:
    """What the tables call the model: a shipped model's name, or the checkpoint's path."""
    from qfaap.shipped.registry import shipped_model, shipped_model_of

    shipped = shipped_model() if not checkpoint else shipped_model_of(checkpoint)
    return shipped.name if shipped is not None else str(checkpoint)


def load_policy_and_segmenter(args: argparse.Namespace):
    """``(policy, segmenter)`` as ``qfaap run-frames`` builds them from the same flags (its other settings at
    their defaults; the shipped model and AQP unless ``--checkpoint`` / ``--patch``)."""
    from qfaap.policy.frames import RunFramesConfig, policy_config_of
    from qfaap.policy.grasp_policy import METHOD_SPECS, check_methods, load_policy
    from qfaap.policy.person import make_frame_segmenter
    from qfaap.shipped.registry import resolve_model_files

    methods = check_methods(args.methods)
    cfg = RunFramesConfig(checkpoint=args.checkpoint or "", patch=args.patch, methods=methods,
                          segmenter=args.segmenter, onnx_model=args.onnx_model, crop=args.crop, device=args.device)
    needs_patch = any(METHOD_SPECS[m].patch == "aqp" for m in methods)
    checkpoint, patch = resolve_model_files(cfg.checkpoint, cfg.patch, needs_patch=needs_patch, log=print)
    segmenter = make_frame_segmenter(cfg.segmenter, cfg.onnx_model)   # as run_frames makes it
    policy = load_policy(checkpoint, patch, policy_config_of(cfg), cfg.device)
    policy.check(methods)
    return policy, TimedSegmenter(segmenter)


def policy_on(policy, frame: RealFrame, methods: Sequence[str], segmenter, crop: str):
    """One :class:`qfaap.policy.frames.FrameResult` of ``frame`` through ``policy`` (run-frames' loop)."""
    from qfaap.policy.frames import policy_frames

    return next(policy_frames(policy, [(frame.key, frame.rgb, frame.depth)], methods=list(methods),
                              segmenter=segmenter, crop=crop, intrinsics=frame.intr))


class Judged(NamedTuple):
    """A method's grasp on a frame as the figure needs it: the fitted-frame grasp (None: none), the fitted
    camera, the policy's mask, the outcome and the jaw-hand distance."""

    grasp: np.ndarray | None
    fitted: Intrinsics | None
    mask: np.ndarray | None
    outcome: str
    jaw_mm: float


def judge(frame: RealFrame, truth: Truth, method: str, policy, segmenter: TimedSegmenter,
          crop: str) -> tuple[dict, Judged]:
    """The frame's row for ``method`` (its outcome, jaw-hand distance and seconds) and what the figure needs."""
    from qfaap.errors import QfaapError

    base = frame_row(frame, truth)
    try:
        r = policy_on(policy, frame, [method], segmenter, crop)
    except QfaapError as exc:   # the policy refuses the frame (e.g. no table plane): no grasp, with its reason
        return ({**base, "method": method, "outcome": "no grasp", "reason": str(exc).splitlines()[0]},
                Judged(None, None, None, "no grasp", float("nan")))
    out = r.outputs[method]
    g = out.grasp
    row = {**base, "method": method, "hand_px": int(r.mask.sum()),
           "seconds": round(r.seconds + segmenter.seconds, 4), "segment_seconds": round(segmenter.seconds, 4)}
    if g is None:
        return ({**row, "outcome": "no grasp", "reason": out.no_grasp_reason or ""},
                Judged(None, r.intrinsics, r.mask, "no grasp", float("nan")))
    u, v = to_original(float(g[0]), float(g[1]), r.intrinsics, frame.intr)
    oc = outcome(u, v, truth)
    jaw = jaw_hand_mm(g, r.depth, r.intrinsics, policy.cfg, truth)
    row.update(outcome=oc, jaw_hand_mm="" if not np.isfinite(jaw) else round(jaw, 1), grasp_u=round(u, 1),
               grasp_v=round(v, 1), grasp=" ".join(f"{x:.3f}" for x in g[:4]), quality=round(float(g[5]), 3),
               reason="")
    return row, Judged(np.asarray(g, dtype=np.float64), r.intrinsics, r.mask, oc, jaw)


def frame_row(frame: RealFrame, truth: Truth) -> dict:
    """The columns of a frame's rows that do not depend on the method."""
    held = sorted(n for n, h in truth.held.items() if h)
    free = sorted(n for n, h in truth.held.items() if not h)
    return {"view": frame.view, "frame": frame.frame, "keypoints": int(np.isfinite(truth.p3d).all(axis=1).sum()),
            "has_hand": truth.has_hand, "arm_px": int(truth.arm.sum()), "held": " ".join(held),
            "free": " ".join(free), "two_blocks": truth.two_blocks}


def run_protocol(frames: list[RealFrame], policy, segmenter: TimedSegmenter, methods: Sequence[str], crop: str,
                 log: Callable[[str], None] = print) -> tuple[list[dict], list[dict], dict]:
    """``(rows, segmenter rows, {(key, method): Judged})`` of every frame and method."""
    from qfaap.errors import QfaapError

    rows, seg_rows, judged = [], [], {}
    warmed: set[str] = set()
    for frame in frames:
        truth = truth_of(frame)
        if frame.view not in warmed:   # the first pass of a process (and of a new frame size) is slower
            with contextlib.suppress(QfaapError):   # a frame the policy refuses is judged below
                policy_on(policy, frame, methods, segmenter, crop)
            warmed.add(frame.view)
        for m in methods:
            row, j = judge(frame, truth, m, policy, segmenter, crop)
            rows.append(row)
            judged[(frame.key, m)] = j
        mask = next((j.mask for (k, _), j in judged.items() if k == frame.key and j.mask is not None), None)
        fitted = next((j.fitted for (k, _), j in judged.items() if k == frame.key and j.fitted is not None), None)
        inside, counted = (0, 0) if mask is None else keypoints_in_mask(frame.keypoints, mask, fitted, frame.intr)
        seg_rows.append({"set": "dexycb-dev", "item": frame.key, "mask_px": 0 if mask is None else int(mask.sum()),
                         "keypoints_inside": inside, "keypoints": counted})
        log(f"{frame.key}: hand {'yes' if truth.has_hand else 'no'}, held {frame_row(frame, truth)['held'] or '-'}; "
            + ", ".join(f"{r['method']}: {r['outcome']}" for r in rows[-len(methods):]))
    return rows, seg_rows, judged


# ----------------------------------------------------------------------------- HandSegmentationCV


def handseg_rows(segmenter: Callable, folder: Path) -> list[dict]:
    """IoU, recall and precision of ``segmenter`` (RGB only) on each development image of ``folder/{rgb,mask}``."""
    from qfaap.data.io import read_rgb

    images = sorted(p for p in (folder / "rgb").glob("*.jpg") if p.stem.isdigit())
    if not images:
        raise _die(f"{folder / 'rgb'}: no NN.jpg images")
    check_images([int(p.stem) for p in images])   # 11-30 are held out: refused, never read
    rows = []
    for p in images:
        mask_file = folder / "mask" / f"{p.stem}.png"
        true = cv2.imread(str(mask_file), cv2.IMREAD_GRAYSCALE)
        if true is None:
            raise _die(f"{mask_file}: cannot read the true mask")
        pred = np.asarray(segmenter(read_rgb(p), None), dtype=bool)
        true = true > 127
        inter, union = int((pred & true).sum()), int((pred | true).sum())
        rows.append({"set": "handseg", "item": p.stem, "mask_px": int(pred.sum()), "true_px": int(true.sum()),
                     "iou": round(inter / union, 4) if union else 1.0,
                     "recall": round(inter / int(true.sum()), 4) if true.any() else 1.0,
                     "precision": round(inter / int(pred.sum()), 4) if pred.any() else 0.0})
    return rows


# ----------------------------------------------------------------------------- the summary and its Markdown

def _median(values: Iterable[float]) -> float | str:
    v = [float(x) for x in values]
    return round(statistics.median(v), 4) if v else ""


def summary_rows(rows: list[dict], seg_rows: list[dict], *, model: str, segmenter: str, crop: str,
                 machine: str) -> list[dict]:
    """The summary CSV: a ``methods`` row per method, a ``segmenter`` row per data set (module docstring)."""
    views = " ".join(sorted({r["view"] for r in rows}, reverse=True))
    common = {"model": model, "segmenter": segmenter, "crop": crop, "views": views, "machine": machine}
    out = []
    for m in dict.fromkeys(r["method"] for r in rows):
        rs = [r for r in rows if r["method"] == m]
        two = [r for r in rs if r["two_blocks"]]
        hand = [r for r in rs if r["has_hand"]]
        jaw = [float(r["jaw_hand_mm"]) for r in hand if r.get("jaw_hand_mm", "") != ""]
        secs = [float(r["seconds"]) for r in rs if r.get("seconds") is not None]
        counts = {f"on_{o.replace(' ', '_')}": sum(r["outcome"] == o for r in two) for o in OUTCOMES[:-1]}
        out.append({"table": "methods", **common, "method": m, "frames": len(rs), "two_block_frames": len(two),
                    **counts, "no_grasp": sum(r["outcome"] == "no grasp" for r in two),
                    "on_hand_or_arm_all": sum(r["outcome"] == "hand or arm" for r in rs), "hand_frames": len(hand),
                    "jaw_within_10mm": sum(j < JAW_NEAR_MM for j in jaw),
                    "median_jaw_mm": "" if not jaw else round(statistics.median(jaw), 1),
                    "seconds_per_frame": round(statistics.mean(secs), 3) if secs else ""})
    dex = [r for r in seg_rows if r["set"] == "dexycb-dev"]
    if dex:
        out.append({"table": "segmenter", **common, "method": "", "set": "dexycb-dev", "frames": len(dex),
                    "keypoints_inside": sum(r["keypoints_inside"] for r in dex),
                    "keypoints": sum(r["keypoints"] for r in dex)})
    hs = [r for r in seg_rows if r["set"] == "handseg"]
    if hs:
        out.append({"table": "segmenter", **common, "method": "", "set": "handseg", "frames": len(hs),
                    "items": " ".join(r["item"] for r in hs), "iou_median": _median(r["iou"] for r in hs),
                    "iou_mean": round(statistics.mean(r["iou"] for r in hs), 4),
                    "recall_median": _median(r["recall"] for r in hs),
                    "precision_median": _median(r["precision"] for r in hs)})
    return out


def _fixed(value: str, digits: int) -> str:
    return f"{float(value):.{digits}f}" if value not in ("", None) else "-"


def _of(k: str, n: str) -> str:
    return f"{k} / {n}" if n not in ("", "0") else "-"


def methods_table(rows: list[dict]) -> list[str]:
    """The Markdown lines of the methods table."""
    lines = ["<!-- table: real_hands -->",
             "| model | segmenter | method | frames where the hand holds one block and the other lies free | "
             "on the hand or arm | "
             "on the held block | on the free block | on the table or elsewhere | no grasp | "
             "on the hand or arm (all frames) | jaw within 10 mm of the hand (frames with a hand) | "
             "median jaw-hand mm | s per frame |",
             "|---|---|---|:---:|:---:|:---:|:---:|:---:|:---:|:---:|:---:|:---:|:---:|"]
    for r in rows:
        lines.append(f"| {r['model']} | {r['segmenter']} | {r['method']} | {r['two_block_frames']} | {r['on_hand_or_arm']} | {r['on_held_block']} | "
                     f"{r['on_free_block']} | {r['on_table']} | {r['no_grasp']} | "
                     f"{_of(r['on_hand_or_arm_all'], r['frames'])} | {_of(r['jaw_within_10mm'], r['hand_frames'])} | "
                     f"{r['median_jaw_mm'] or '-'} | {_fixed(r['seconds_per_frame'], 2)} |")
    return lines


def segmenter_table(rows: list[dict]) -> list[str]:
    """The Markdown lines of the segmenter table (one row per segmenter)."""
    lines = ["<!-- table: real_hands_segmenter -->",
             "| segmenter | visible labelled keypoints inside the mask (development views) | "
             "HandSegmentationCV, RGB only: IoU median (mean) | recall (median) | precision (median) |",
             "|---|:---:|:---:|:---:|:---:|"]
    for name in dict.fromkeys(r["segmenter"] for r in rows):
        dex = next((r for r in rows if r["segmenter"] == name and r["set"] == "dexycb-dev"), None)
        hs = next((r for r in rows if r["segmenter"] == name and r["set"] == "handseg"), None)
        kp = "-"
        if dex and int(dex["keypoints"]):
            inside, n = int(dex["keypoints_inside"]), int(dex["keypoints"])
            kp = f"{inside} / {n} ({100 * inside / n:.1f} %)"   # one decimal: the goal is 98 %, not 97.6
        iou = "-" if hs is None else (f"{float(hs['iou_median']):.2f} ({float(hs['iou_mean']):.2f}), "
                                      f"images {hs['items']}")
        rec = "-" if hs is None else f"{float(hs['recall_median']):.2f}"
        prec = "-" if hs is None else f"{float(hs['precision_median']):.2f}"
        lines.append(f"| {name} | {kp} | {iou} | {rec} | {prec} |")
    return lines


def report(rows: list[dict], made_by: str) -> str:
    """The Markdown results file from the summary CSV's rows and the command that made them."""
    methods = [r for r in rows if r["table"] == "methods"]
    seg = [r for r in rows if r["table"] == "segmenter"]
    first = (methods or seg)[0]
    segmenters = " and ".join(f"`{n}`" for n in dict.fromkeys(r["segmenter"] for r in methods or seg))
    commands = "; ".join(f"`{c}`" for c in made_by.splitlines() if c.strip())
    lines = ["# Real hands: the policy on real RGB-D frames of a person's hand", "",
             f"Made by `bash scripts/results/real_hands.sh`, which ran {commands}.", "",
             f"Frames: views {first['views']} of hankpan99/DexYCB-Reproduction (its development views; the six "
             "others are a held-out test), the hand's 21 keypoints labelled by hand; each frame fitted to the model "
             f"with `--crop {first['crop']}` and its hand segmented by {segmenters}, as `qfaap run-frames` "
             "does. The truth (defined in `scripts/results/real_hands.py`): the visible keypoints with their depth, "
             "the forearm (what stands above the table or has no depth, grown from the wrist), the blue and "
             f"green blocks by colour above the table, a block within {HELD_MM:.0f} mm of a keypoint held. The "
             "outcome columns count the frames where the hand holds one block and the other lies free; the jaw "
             "distance is from what the two fingers sweep as they close, at the gripper pose the policy sends, to "
             "the nearest keypoint or forearm point. Seconds: the segmenter and the method alone, per frame, "
             f"{first['machine']}.", ""]
    if seg:   # said before the tables: a quoted table runs from its marker to the next one
        lines += ["The second table scores the segmenter: the mask the policy got on the same frames (the "
                  "keypoints mapped into the fitted frame), and the segmenter on RGB alone on HandSegmentationCV's "
                  "development images (01-10; 11-30 are a held-out test).", ""]
    if methods:
        lines += methods_table(methods) + [""]
    if seg:
        lines += segmenter_table(seg) + [""]
    return "\n".join(lines)


def report_from_csv(csv_path: Path, out: Path) -> Path:
    """``out`` rebuilt from a summary CSV and the ``<stem>.made_by.txt`` beside it (what regenerate.sh runs)."""
    made_by_file = csv_path.with_name(f"{csv_path.stem}.made_by.txt")
    if not made_by_file.is_file():
        raise _die(f"{made_by_file}: missing (the command that made {csv_path.name})")
    return atomic_write_text(out, report(read_csv(csv_path), made_by_file.read_text().strip()))


# ----------------------------------------------------------------------------- the picture

METHOD_COLOURS = [(255, 60, 60), (255, 170, 0), (200, 80, 255), (0, 200, 255), (255, 255, 255), (120, 255, 120)]


def pick_figure_frame(rows: list[dict]) -> str | None:
    """The two-block frame whose methods' outcomes differ most (then: ``recommended`` on the free block while
    another method is on the hand or arm; then the earliest); None without a two-block frame."""
    keys: dict[str, list[dict]] = {}
    for r in rows:
        if r["two_blocks"]:
            keys.setdefault(f"{r['view']}_{int(r['frame']):06d}", []).append(r)

    def score(item):
        key, rs = item
        outcomes = {r["outcome"] for r in rs}
        rec_free = any(r["method"] == "recommended" and r["outcome"] == "free block" for r in rs)
        return (len(outcomes), rec_free and "hand or arm" in outcomes)

    return max(keys.items(), key=score)[0] if keys else None


def figure(frame: RealFrame, truth: Truth, judged: dict[str, Judged]) -> np.ndarray:
    """The colour frame with the segmenter's hand mask outlined (green), the true hand and forearm (magenta),
    the labelled keypoints (yellow dots), and each method's grasp rectangle in its colour (the long sides the
    opening, the short ones the jaws); a legend band on top (uint8 RGB)."""
    from qfaap.grasp import rects_to_corners
    from qfaap.plots import outline

    h, w = frame.rgb.shape[:2]
    img = frame.rgb.copy()
    mask = next((j.mask for j in judged.values() if j.mask is not None), None)
    if mask is not None:
        big = cv2.resize(mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
        img = outline(img, big.astype(bool), (0, 230, 0))
    img = outline(img, truth.person, (255, 0, 255))
    for x, y in frame.keypoints[np.isfinite(truth.p3d).all(axis=1), :2]:
        cv2.circle(img, (int(round(x)), int(round(y))), 2, (255, 230, 0), -1, cv2.LINE_AA)
    band = np.full((20 * len(judged) + 8, w, 3), 255, np.uint8)
    for i, (method, j) in enumerate(judged.items()):
        colour = METHOD_COLOURS[i % len(METHOD_COLOURS)]
        jaw = "" if not np.isfinite(j.jaw_mm) else f", jaw {j.jaw_mm:.0f} mm from the hand"
        cv2.rectangle(band, (6, 6 + 20 * i), (20, 20 + 20 * i), colour, -1)
        cv2.putText(band, f"{method}: {j.outcome}{jaw}", (26, 18 + 20 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 1, cv2.LINE_AA)
        if j.grasp is None:
            continue
        g = j.grasp[:5].copy()
        g[3], g[4] = max(g[3], 2.0), max(g[4], 2.0)
        c = rects_to_corners(g[None])[0]
        u, v = to_original(c[:, 0], c[:, 1], j.fitted, frame.intr)
        pts = np.round(np.stack([u, v], axis=1)).astype(np.int32)
        cv2.polylines(img, [pts], True, colour, max(2, 5 - i), cv2.LINE_AA)   # thinner on top: a shared grasp shows
    title = np.full((22, w, 3), 255, np.uint8)
    cv2.putText(title, f"{frame.key}: green the segmenter's mask, magenta the true hand and forearm, dots the "
                "keypoints", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([title, band, img], axis=0)


# ----------------------------------------------------------------------------- the command


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    from qfaap.policy.frames import SEGMENTERS

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", nargs="+", type=Path, help="folders of development-view frames (dexycb-dev layout)")
    ap.add_argument("--out", type=Path, required=True, help="the run folder (with --from-csv: the Markdown file)")
    ap.add_argument("--from-csv", type=Path, help="rebuild --out (Markdown) from this summary CSV alone")
    ap.add_argument("--handseg", type=Path, help="HandSegmentationCV 01-10 as DIR/{rgb,mask}/NN: the segmenter's IoU")
    ap.add_argument("--segmenter", default=run_frames_default("segmenter"), choices=SEGMENTERS,
                    help="hand segmenter (default: qfaap run-frames' default)")
    ap.add_argument("--onnx-model", help="ONNX hand-segmentation model (--segmenter onnx)")
    ap.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS))
    ap.add_argument("--crop", default="resize", help="run-frames --crop (default resize: the whole frame)")
    ap.add_argument("--checkpoint", default="", help="model (default: the shipped default; a shipped model's "
                    "model.pt brings its AQP)")
    ap.add_argument("--patch", default=None, help="AQP (default: the shipped model's)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--depth-scale", type=float, default=0.001, help="metres per depth unit (DexYCB: millimetres)")
    ap.add_argument("--max-frames", type=int, default=0, help="at most this many frames per view (0: all)")
    ap.add_argument("--figure", help="VIEW_FRAME of the picture, e.g. 141722075121_000048 (default: picked)")
    ap.add_argument("--machine", default="", help="what ran it, for the seconds column (default: N CPU cores)")
    args = ap.parse_args(argv)
    if args.from_csv is None and not args.data:
        ap.error("--data DIR is needed (or --from-csv SUMMARY)")
    return args


def write_run(args: argparse.Namespace, made_by: str) -> Path:
    """The whole protocol into ``args.out``; returns the Markdown file."""
    import os

    frames = load_frames(args.data, args.depth_scale, args.max_frames)
    policy, segmenter = load_policy_and_segmenter(args)
    rows, seg_rows, judged = run_protocol(frames, policy, segmenter, args.methods, args.crop)
    if args.handseg:
        seg_rows += handseg_rows(segmenter.segmenter, args.handseg)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "frames.csv", rows)
    write_csv(out / "segmenter.csv", seg_rows)
    machine = args.machine or f"{os.cpu_count()} CPU cores"
    write_csv(out / "summary.csv", summary_rows(rows, seg_rows, model=model_label(args.checkpoint),
                                                segmenter=args.segmenter, crop=args.crop, machine=machine))
    atomic_write_text(out / "summary.made_by.txt", made_by + "\n")
    key = args.figure or pick_figure_frame(rows)
    frame = next((f for f in frames if f.key == key), None)
    if args.figure and frame is None:
        raise _die(f"--figure {args.figure}: no such frame among {len(frames)} read")
    if frame is not None:
        atomic_imwrite(out / "real_hands.png", figure(frame, truth_of(frame),
                                                      {m: judged[(key, m)] for m in args.methods}), rgb=True)
        print(f"figure: {key} -> {out / 'real_hands.png'}")
    return report_from_csv(out / "summary.csv", out / "real_hands.md")


def main(argv: list[str] | None = None) -> int:
    from qfaap.errors import QfaapError

    args = parse_args(argv)
    try:
        if args.from_csv is not None:
            print(report_from_csv(args.from_csv, args.out))
            return 0
        given = sys.argv[1:] if argv is None else argv
        md = write_run(args, shlex.join(["python", "scripts/results/real_hands.py", *given]))
    except QfaapError as exc:   # a bad file or setting of qfaap's readers: one line naming it
        raise _die(str(exc).splitlines()[0]) from None
    print(md.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
