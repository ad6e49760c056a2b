"""The xArm gripper in 3D, and whether a grasp's gripper would touch the hand or hit the scene (depth only).

The gripper is a stack of horizontal slabs measured from the simulator's collision shapes
(``scripts/gripper_profile.py`` → ``xarm_gripper.json``): at each opening and in each 3 mm band of height
above the TCP, the interval each side occupies along the closing axis ``u`` and along the jaw axis ``v``.
A grasp poses it: the TCP at the grasp centre's surface point plus the grasp depth, ``u`` along the closing
direction, ``w`` up the tool axis (towards the camera). The check, after the model-free collision tests of
grasp planners (graspnet-baseline's collision detector, GPD's finger and hand boxes, Dex-Net's approach
sweep), written for the slab model:

* **hand** (zero tolerance): a hand point (the depth back-projected inside the hand mask) inside the gripper
  swept down the approach (from ``approach_mm`` above the grasp), or between the closing fingers, with every
  slab grown by the clearance, rejects the grasp; so a grasp centred on a finger is rejected whatever the
  opening, and so is one whose approach passes over the hand;
* **scene**: points of objects or the table inside the fingers at the grasp, beyond ``scene_share`` of the
  points under the fingers' footprint, reject it as a scene collision.

Everything is vectorised over the candidates; nothing here imports PyBullet.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

PROFILE = Path(__file__).with_name("xarm_gripper.json")
#: the pre-grasp height the robot descends from (qfaap.sim.robot.Robot.execute_grasp's pregrasp_height)
APPROACH_MM = 100.0


@dataclass(frozen=True)
class GripperSlabs:
    """The measured gripper: ``slabs[o, b, side] = [u_lo, u_hi, v_lo, v_hi]`` (mm; NaN where the band is empty).

    ``openings_mm[o]`` are the tabulated finger openings, ``bands_mm[b]`` the bottoms of the height bands
    (``band_mm`` thick, height above the TCP along the tool axis), ``side`` 0 = ``u < 0``, 1 = ``u > 0``.
    """

    openings_mm: np.ndarray
    bands_mm: np.ndarray
    band_mm: float
    slabs: np.ndarray

    def snap(self, opening_mm: np.ndarray) -> np.ndarray:
        """The tabulated opening each commanded one is drawn at: the smallest that is at least it (clipped)."""
        o = np.minimum(np.asarray(opening_mm, dtype=np.float64), self.openings_mm[-1])
        idx = np.minimum(np.searchsorted(self.openings_mm, o - 1e-9), len(self.openings_mm) - 1)
        return self.openings_mm[idx]

    def at(self, opening_mm: float) -> np.ndarray:
        """The slabs ``(B, 2, 4)`` at the smallest tabulated opening that is at least ``opening_mm`` (clipped):
        the fingers are never drawn closer than they are."""
        i = int(np.searchsorted(self.openings_mm, min(opening_mm, self.openings_mm[-1]) - 1e-9))
        return self.slabs[min(i, len(self.openings_mm) - 1)]


@lru_cache(maxsize=None)
def load_gripper(path: str | None = None) -> GripperSlabs:
    """The gripper table (``xarm_gripper.json`` beside this module unless ``path`` names another)."""
    data = json.loads(Path(path or PROFILE).read_text())
    bands = np.asarray(data["bands_mm"], dtype=np.float64)
    slabs = np.full((len(data["openings_mm"]), len(bands), 2, 4), np.nan)
    for o, rows in enumerate(data["slabs"]):
        for b, row in enumerate(rows):
            for s, side in enumerate(("left", "right")):
                if side in row:
                    slabs[o, b, s] = row[side]
    return GripperSlabs(np.asarray(data["openings_mm"], dtype=np.float64), bands, float(data["band_mm"]), slabs)


def _union_over_bands(slabs: np.ndarray, below: int, above: int) -> np.ndarray:
    """Per band, the hull (min lo, max hi) of the slabs from ``below`` bands under it to ``above`` bands over it
    (``slabs`` ``(B, ..., 4)``; NaN only where the whole window is empty)."""
    lo, hi = slabs[..., [0, 2]], slabs[..., [1, 3]]
    out = np.full_like(slabs, np.nan)
    for b in range(slabs.shape[0]):
        window = slice(max(0, b - below), b + above + 1)
        out[b, ..., [0, 2]] = np.moveaxis(np.fmin.reduce(lo[window], axis=0), -1, 0)
        out[b, ..., [1, 3]] = np.moveaxis(np.fmax.reduce(hi[window], axis=0), -1, 0)
    return out


def _closing_region(slabs: np.ndarray) -> np.ndarray:
    """``(B, 4)`` per band: the space between the two fingers where both stand apart (the closing sweep); NaN
    elsewhere."""
    left, right = slabs[:, 0], slabs[:, 1]
    apart = np.isfinite(left[:, 0]) & np.isfinite(right[:, 0]) & (left[:, 1] < 0) & (right[:, 0] > 0)
    region = np.stack([left[:, 1], right[:, 0], np.fmin(left[:, 2], right[:, 2]), np.fmax(left[:, 3], right[:, 3])],
                      axis=1)
    region[~apart] = np.nan
    return region


@lru_cache(maxsize=64)
def hand_envelope(opening_mm: float, clearance_mm: float, approach_mm: float = APPROACH_MM
                  ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """What a hand point must stay out of, per height band: ``(boxes (B', 3, 4), bands (B',), band, top)``.

    Three boxes a band (``[u_lo, u_hi, v_lo, v_hi]``): the two sides swept down the approach, and the closing
    region, each grown by ``clearance_mm`` in ``u``, ``v`` and height. Bands run from ``clearance_mm`` under the
    lowest slab to the top of the gripper at the pre-grasp height.
    """
    g = load_gripper()
    at = g.at(opening_mm)
    n_up = int(np.ceil(approach_mm / g.band_mm))
    n_c = int(np.ceil(clearance_mm / g.band_mm))
    # extend the table upwards by the approach (and both ways by the clearance) before sweeping it
    pad_lo, pad_hi = n_c, n_up + n_c
    ext = np.concatenate([np.full((pad_lo, 2, 4), np.nan), at, np.full((pad_hi, 2, 4), np.nan)])
    swept = _union_over_bands(ext, below=n_up, above=0)
    closing = _closing_region(ext)
    boxes = np.concatenate([swept, closing[:, None, :]], axis=1)
    boxes = _union_over_bands(boxes, below=n_c, above=n_c)
    boxes[..., [0, 2]] -= clearance_mm
    boxes[..., [1, 3]] += clearance_mm
    bands = g.bands_mm[0] + g.band_mm * (np.arange(len(ext)) - pad_lo)
    return boxes, bands, g.band_mm, float(bands[-1] + g.band_mm)


def grasp_frame(points: np.ndarray, tcp: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Camera-frame points ``(N, 3)`` (m) in each grasp's frame: ``(K, N, 3)`` (mm) as ``(u, v, w)``.

    ``tcp`` ``(K, 3)`` are the TCP targets in the camera frame (x right, y down, z along the optical axis),
    ``angle`` ``(K,)`` the image grasp angles (counter-clockwise on screen): ``u`` is the closing direction
    ``(cos a, -sin a, 0)``, ``w`` points up the optical axis towards the camera, ``v = w × u``.
    """
    d = points[None, :, :] - tcp[:, None, :]
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    u = d[..., 0] * c - d[..., 1] * s
    v = -d[..., 0] * s - d[..., 1] * c
    w = -d[..., 2]
    return 1000.0 * np.stack([u, v, w], axis=-1)


def _inside(boxes: np.ndarray, bands: np.ndarray, band: float, pts: np.ndarray) -> np.ndarray:
    """``(K, N)``: points ``pts`` ``(K, N, 3)`` (u, v, w mm) inside one of the boxes of their height band."""
    idx = np.floor((pts[..., 2] - bands[0]) / band).astype(np.int64)
    valid = (idx >= 0) & (idx < len(bands))
    b = boxes[np.clip(idx, 0, len(bands) - 1)]           # (K, N, nbox, 4)
    u, v = pts[..., 0:1], pts[..., 1:2]
    with np.errstate(invalid="ignore"):
        hit = (u >= b[..., 0]) & (u <= b[..., 1]) & (v >= b[..., 2]) & (v <= b[..., 3])
    return valid & hit.any(axis=-1)


def hand_hits(hand_points: np.ndarray, tcp: np.ndarray, angle: np.ndarray, opening_mm: np.ndarray,
              clearance_mm: float, approach_mm: float = APPROACH_MM) -> np.ndarray:
    """``(K,)``: how many hand points each grasp's gripper (swept down the approach, grown by the clearance, with
    the closing region between its fingers) would touch. Zero means the grasp clears the hand."""
    k = len(tcp)
    out = np.zeros(k, dtype=np.int64)
    if not len(hand_points) or not k:
        return out
    pts = grasp_frame(hand_points, tcp, angle)
    opening_mm = load_gripper().snap(opening_mm)   # at most one envelope per tabulated opening
    for o in np.unique(opening_mm):
        sel = opening_mm == o
        boxes, bands, band, _ = hand_envelope(float(o), float(clearance_mm), float(approach_mm))
        out[sel] = _inside(boxes, bands, band, pts[sel]).sum(axis=1)
    return out


def _finger_slabs(opening_mm: float) -> tuple[np.ndarray, np.ndarray, float]:
    """``(B, 2, 4)`` the finger slabs at the grasp (bands where the two sides stand apart), NaN elsewhere."""
    g = load_gripper()
    at = g.at(opening_mm).copy()
    apart = np.isfinite(_closing_region(at)[:, 0])
    at[~apart] = np.nan
    return at, g.bands_mm, g.band_mm


def scene_shares(scene_points: np.ndarray, tcp: np.ndarray, angle: np.ndarray, opening_mm: np.ndarray,
                 margin_mm: float = 3.0) -> np.ndarray:
    """``(K,)``: the share of the scene points under each grasp's finger footprint that lie inside its fingers
    (more than ``margin_mm`` above the finger's lowest band: a fingertip brushing a surface is no collision)."""
    k = len(tcp)
    out = np.zeros(k)
    if not len(scene_points) or not k:
        return out
    pts = grasp_frame(scene_points, tcp, angle)
    opening_mm = load_gripper().snap(opening_mm)
    for o in np.unique(opening_mm):
        sel = opening_mm == o
        fingers, bands, band = _finger_slabs(float(o))
        rows = np.flatnonzero(np.isfinite(fingers[:, 0, 0]))
        if not len(rows):
            continue
        # the footprint: the fingers' union over their height, seen from above
        foot = np.stack([np.nanmin(fingers[rows][..., 0], axis=0), np.nanmax(fingers[rows][..., 1], axis=0),
                         np.nanmin(fingers[rows][..., 2], axis=0), np.nanmax(fingers[rows][..., 3], axis=0)], axis=1)
        p = pts[sel]
        u, v = p[..., 0:1], p[..., 1:2]
        under = ((u >= foot[:, 0]) & (u <= foot[:, 1]) & (v >= foot[:, 2]) & (v <= foot[:, 3])).any(axis=-1)
        lifted = p.copy()
        lifted[..., 2] -= margin_mm     # a point counts once it is margin_mm into the finger
        inside = _inside(fingers, bands, band, lifted) & under
        n_under = under.sum(axis=1)
        out[sel] = np.where(n_under > 0, inside.sum(axis=1) / np.maximum(n_under, 1), 0.0)
    return out
