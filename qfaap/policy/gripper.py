"""The robot's end in 3D, and whether a grasp would bring it near the hand or hit the scene (depth only).

The robot's end is a stack of horizontal slabs measured from the simulator's collision shapes
(``scripts/gripper_profile.py`` → ``xarm_gripper.json``): at each opening and in each 3 mm band of height
above the TCP, the interval each side of the xArm gripper occupies along the closing axis ``u`` and along
the jaw axis ``v``; and, apart (they do not move with the fingers), the wrist camera's housing and link 6.
The frame is the gripper's own and right-handed (``u`` its y axis, ``v`` its x axis, the camera on +v, ``w``
up the tool axis from the TCP): :func:`grasp_frame` puts points into it from a grasp's pose
(:class:`qfaap.policy.pose.GraspPoses`, the pose the robot executes), so the camera's side is where the
robot carries it at any yaw. The check, after the model-free collision tests of grasp planners
(graspnet-baseline's collision detector, GPD's finger and hand boxes, Dex-Net's approach sweep), written
for the slab model:

* **hand** (zero tolerance): a hand point (the depth back-projected inside the hand mask) inside what the
  robot's end sweeps, with every slab grown by the clearance, rejects the grasp: the gripper and the wrist
  swept down the approach (from ``approach_mm`` above the grasp), the fingers at every opening of the
  closing sweep (they swing down as they close), the space between the fingers, and the closed gripper and
  the wrist swept up the lift (``lift_mm``); so a grasp centred on a finger is rejected whatever the
  opening, and so is one whose approach passes over the hand or whose camera comes down on the forearm;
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

from ..sim.xarm import LIFT_HEIGHT, PREGRASP_HEIGHT
from .config import PolicyError

PROFILE = Path(__file__).with_name("xarm_gripper.json")
PROFILE_FORMAT = "qfaap-gripper-slabs/2"
#: the straight descent the robot makes from its pre-grasp pose, and its lift after closing (qfaap.sim.xarm)
APPROACH_MM = 1000.0 * PREGRASP_HEIGHT
LIFT_MM = 1000.0 * LIFT_HEIGHT
#: hand points x candidates put into the grasp frame at once (bounds the memory of a whole-map search)
CHUNK = 1_500_000


@dataclass(frozen=True)
class GripperSlabs:
    """The measured robot end: ``slabs[o, b, side] = [u_lo, u_hi, v_lo, v_hi]`` (mm; NaN where the band is empty)
    of the gripper, ``wrist[b, side]`` of the camera housing and link 6.

    ``openings_mm[o]`` are the tabulated finger openings, ``bands_mm[b]`` the bottoms of the height bands
    (``band_mm`` thick, height above the TCP along the tool axis), ``side`` 0 = ``u < 0``, 1 = ``u > 0``.
    """

    openings_mm: np.ndarray
    bands_mm: np.ndarray
    band_mm: float
    slabs: np.ndarray
    wrist: np.ndarray

    def index(self, opening_mm: float) -> int:
        """The index of the smallest tabulated opening that is at least ``opening_mm`` (clipped to the stroke)."""
        i = int(np.searchsorted(self.openings_mm, min(opening_mm, self.openings_mm[-1]) - 1e-9))
        return min(i, len(self.openings_mm) - 1)

    def snap(self, opening_mm: np.ndarray) -> np.ndarray:
        """The tabulated opening each commanded one is drawn at: the smallest that is at least it (clipped)."""
        o = np.minimum(np.asarray(opening_mm, dtype=np.float64), self.openings_mm[-1])
        idx = np.minimum(np.searchsorted(self.openings_mm, o - 1e-9), len(self.openings_mm) - 1)
        return self.openings_mm[idx]

    def at(self, opening_mm: float) -> np.ndarray:
        """The gripper's slabs ``(B, 2, 4)`` at the smallest tabulated opening that is at least ``opening_mm``
        (clipped): the fingers are never drawn closer than they are."""
        return self.slabs[self.index(opening_mm)]

    def end(self, opening_mm: float) -> np.ndarray:
        """``(B, 4, 4)``: the gripper's two sides at ``opening_mm`` and the wrist's two (the whole robot end)."""
        return np.concatenate([self.at(opening_mm), self.wrist], axis=1)


def _slab_array(rows: list[dict], n_bands: int) -> np.ndarray:
    out = np.full((n_bands, 2, 4), np.nan)
    for b, row in enumerate(rows):
        for s, side in enumerate(("left", "right")):
            if side in row:
                out[b, s] = row[side]
    return out


@lru_cache(maxsize=None)
def load_gripper(path: str | None = None) -> GripperSlabs:
    """The robot-end table (``xarm_gripper.json`` beside this module unless ``path`` names another)."""
    p = Path(path or PROFILE)
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise PolicyError(f"cannot read the gripper profile {p}: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != PROFILE_FORMAT:
        raise PolicyError(f"{p} is not a {PROFILE_FORMAT} gripper profile (remake it: python "
                          "scripts/gripper_profile.py)")
    bands = np.asarray(data["bands_mm"], dtype=np.float64)
    slabs = np.stack([_slab_array(rows, len(bands)) for rows in data["slabs"]])
    return GripperSlabs(np.asarray(data["openings_mm"], dtype=np.float64), bands, float(data["band_mm"]), slabs,
                        _slab_array(data["wrist"], len(bands)))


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
    """``(B, 4)`` per band: the space between the two fingers where both stand apart; NaN elsewhere."""
    left, right = slabs[:, 0], slabs[:, 1]
    apart = np.isfinite(left[:, 0]) & np.isfinite(right[:, 0]) & (left[:, 1] < 0) & (right[:, 0] > 0)
    region = np.stack([left[:, 1], right[:, 0], np.fmin(left[:, 2], right[:, 2]), np.fmax(left[:, 3], right[:, 3])],
                      axis=1)
    region[~apart] = np.nan
    return region


def _closing_sweep(g: GripperSlabs, opening_mm: float) -> np.ndarray:
    """``(B, 2, 4)``: per band and side, the hull of the fingers at every tabulated opening from ``opening_mm``
    down to closed (the closing sweep: the fingertips swing in and down as the gripper closes)."""
    upto = g.index(opening_mm)
    stack = g.slabs[:upto + 1]
    out = np.full(stack.shape[1:], np.nan)
    out[..., [0, 2]] = np.fmin.reduce(stack[..., [0, 2]], axis=0)
    out[..., [1, 3]] = np.fmax.reduce(stack[..., [1, 3]], axis=0)
    return out


@lru_cache(maxsize=64)
def hand_envelope(opening_mm: float, clearance_mm: float, approach_mm: float = APPROACH_MM,
                  lift_mm: float = LIFT_MM) -> tuple[np.ndarray, np.ndarray, float, float]:
    """What a hand point must stay out of, per height band: ``(boxes (B', n, 4), bands (B',), band, top)``.

    The boxes of a band (``[u_lo, u_hi, v_lo, v_hi]``): the robot end's four parts (gripper sides, wrist
    sides) at ``opening_mm`` swept down the approach, the fingers' closing sweep, the closing region, and the
    closed robot end swept up the lift; each grown by ``clearance_mm`` in ``u``, ``v`` and height. Bands run
    from ``clearance_mm`` under the lowest slab to the top of the robot end at the higher of the pre-grasp
    pose and the lift.
    """
    g = load_gripper()
    n_up = int(np.ceil(approach_mm / g.band_mm))
    n_lift = int(np.ceil(lift_mm / g.band_mm))
    n_c = int(np.ceil(clearance_mm / g.band_mm))
    pad_lo, pad_hi = n_c, max(n_up, n_lift) + n_c

    def padded(a: np.ndarray) -> np.ndarray:
        return np.concatenate([np.full((pad_lo,) + a.shape[1:], np.nan), a, np.full((pad_hi,) + a.shape[1:], np.nan)])

    approach = _union_over_bands(padded(g.end(opening_mm)), below=n_up, above=0)
    closing = padded(_closing_sweep(g, opening_mm))
    region = padded(_closing_region(g.at(opening_mm)))[:, None, :]
    lift = _union_over_bands(padded(g.end(0.0)), below=n_lift, above=0)
    boxes = np.concatenate([approach, closing, region, lift], axis=1)
    boxes = boxes[:, np.isfinite(boxes[..., 0]).any(axis=0)]     # drop parts that are empty in every band
    boxes = _union_over_bands(boxes, below=n_c, above=n_c)
    boxes[..., [0, 2]] -= clearance_mm
    boxes[..., [1, 3]] += clearance_mm
    bands = g.bands_mm[0] + g.band_mm * (np.arange(len(boxes)) - pad_lo)
    return boxes, bands, g.band_mm, float(bands[-1] + g.band_mm)


def grasp_frame(points: np.ndarray, tcp: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Points ``(N, 3)`` (m, the frame of ``tcp`` and ``axes``) in each grasp's gripper frame: ``(K, N, 3)`` (mm,
    float32) as ``(u, v, w)``.

    ``tcp`` ``(K, 3)`` are the TCP targets, ``axes`` ``(K, 3, 3)`` the gripper's x, y, z axes as columns
    (:class:`qfaap.policy.pose.GraspPoses`): ``u`` along its y axis (closing), ``v`` along its x axis (jaws,
    the camera's side), ``w = -z`` up the tool axis.
    """
    k = len(tcp)
    frame = 1000.0 * np.stack([axes[:, :, 1], axes[:, :, 0], -axes[:, :, 2]], axis=2)   # (K, 3, 3): mm per m
    # one matrix product for all grasps ((N, 3) @ (3, 3K)), then each grasp's TCP taken off: the points are
    # centred on their mean first, so float32 keeps sub-millimetre precision far from the camera
    centre = points.mean(axis=0) if len(points) else np.zeros(3)
    flat = frame.transpose(1, 0, 2).reshape(3, 3 * k).astype(np.float32)
    p = ((points - centre).astype(np.float32) @ flat).reshape(len(points), k, 3)
    p -= np.einsum("kd,kdc->kc", tcp - centre, frame).astype(np.float32)[None]
    return p.transpose(1, 0, 2)


def _inside(boxes: np.ndarray, bands: np.ndarray, band: float, pts: np.ndarray) -> np.ndarray:
    """``(...)``: points ``pts`` ``(..., 3)`` (u, v, w mm) inside one of the boxes of their height band."""
    flat = pts.reshape(-1, 3)
    idx = np.floor((flat[:, 2] - bands[0]) / band).astype(np.int64)
    out = np.zeros(len(flat), dtype=bool)
    valid = np.flatnonzero((idx >= 0) & (idx < len(bands)))
    order = valid[np.argsort(idx[valid], kind="stable")]
    # band by band: each band's few boxes against its points, no per-point copy of the boxes
    starts = np.searchsorted(idx[order], np.arange(len(bands) + 1))
    for b in np.flatnonzero(np.diff(starts)):
        sel = order[starts[b]:starts[b + 1]]
        box = boxes[b][np.isfinite(boxes[b, :, 0])]
        if not len(box):
            continue
        u, v = flat[sel, 0:1], flat[sel, 1:2]
        out[sel] = ((u >= box[:, 0]) & (u <= box[:, 1]) & (v >= box[:, 2]) & (v <= box[:, 3])).any(axis=1)
    return out.reshape(pts.shape[:-1])


def _bounds(boxes: np.ndarray, bands: np.ndarray, top: float) -> tuple[float, float, float, float, float, float]:
    """The envelope's bounding box ``(u_lo, u_hi, v_lo, v_hi, w_lo, w_hi)`` (mm)."""
    return (float(np.nanmin(boxes[..., 0])), float(np.nanmax(boxes[..., 1])), float(np.nanmin(boxes[..., 2])),
            float(np.nanmax(boxes[..., 3])), float(bands[0]), top)


def _count_inside(points: np.ndarray, tcp: np.ndarray, axes: np.ndarray, envelope) -> np.ndarray:
    """``(K,)``: how many of ``points`` lie inside ``envelope`` (:func:`hand_envelope`) posed at each grasp; the
    candidates are done in chunks, and only the points inside the envelope's bounding box are tested band by
    band."""
    boxes, bands, band, top = envelope
    u0, u1, v0, v1, w0, w1 = _bounds(boxes, bands, top)
    out = np.zeros(len(tcp), dtype=np.int64)
    step = max(1, CHUNK // max(len(points), 1))
    for s in range(0, len(tcp), step):
        p = grasp_frame(points, tcp[s:s + step], axes[s:s + step])
        near = ((p[..., 0] >= u0) & (p[..., 0] <= u1) & (p[..., 1] >= v0) & (p[..., 1] <= v1)
                & (p[..., 2] >= w0) & (p[..., 2] < w1))
        k, n = np.nonzero(near)
        if len(k):
            hit = _inside(boxes, bands, band, p[k, n])
            out[s:s + step] = np.bincount(k[hit], minlength=len(p))
    return out


def hand_hits(hand_points: np.ndarray, tcp: np.ndarray, axes: np.ndarray, opening_mm: np.ndarray,
              clearance_mm: float, approach_mm: float = APPROACH_MM, lift_mm: float = LIFT_MM) -> np.ndarray:
    """``(K,)``: how many hand points each grasp's robot end would touch (:func:`hand_envelope`: swept down the
    approach, closed and lifted, grown by the clearance). Zero means the grasp clears the hand."""
    k = len(tcp)
    out = np.zeros(k, dtype=np.int64)
    if not len(hand_points) or not k:
        return out
    opening_mm = load_gripper().snap(opening_mm)   # at most one envelope per tabulated opening
    for o in np.unique(opening_mm):
        sel = np.flatnonzero(opening_mm == o)
        env = hand_envelope(float(o), float(clearance_mm), float(approach_mm), float(lift_mm))
        out[sel] = _count_inside(hand_points, tcp[sel], axes[sel], env)
    return out


def _finger_slabs(opening_mm: float) -> tuple[np.ndarray, np.ndarray, float]:
    """``(B, 2, 4)`` the finger slabs at the grasp (bands where the two sides stand apart), NaN elsewhere."""
    g = load_gripper()
    at = g.at(opening_mm).copy()
    apart = np.isfinite(_closing_region(at)[:, 0])
    at[~apart] = np.nan
    return at, g.bands_mm, g.band_mm


def scene_shares(scene_points: np.ndarray, tcp: np.ndarray, axes: np.ndarray, opening_mm: np.ndarray,
                 margin_mm: float = 3.0) -> np.ndarray:
    """``(K,)``: the share of the scene points under each grasp's finger footprint that lie inside its fingers
    (more than ``margin_mm`` above the finger's lowest band: a fingertip brushing a surface is no collision)."""
    k = len(tcp)
    out = np.zeros(k)
    if not len(scene_points) or not k:
        return out
    pts = grasp_frame(scene_points, tcp, axes)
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
        # only the few points under a footprint are tested against the fingers (the band sort is the cost)
        kk, nn = np.nonzero(under)
        lifted = p[kk, nn]
        lifted[:, 2] -= margin_mm     # a point counts once it is margin_mm into the finger
        inside = np.bincount(kk[_inside(fingers, bands, band, lifted)], minlength=len(p))
        n_under = under.sum(axis=1)
        out[sel] = np.where(n_under > 0, inside / np.maximum(n_under, 1), 0.0)
    return out
