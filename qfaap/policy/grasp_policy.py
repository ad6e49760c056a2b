"""The QFAAP grasp policy on one RGB(-D) frame (paper Eq. 14-17, SPEC §6).

Per frame and method::

    hand mask M_h  ->  x' = paste(AQP, M_h)  ->  x'' = PQGD(x', M_h, N)  ->  maps = model(x'')
    ->  smoothed Q, angle, width  ->  Q~ = Q with M_h (dilated by a margin) zeroed
    ->  argmax (with a clearance: the best top-K peak whose 3D gripper clears the hand; the recommended
        methods: the best 3D-clear grasp on a free object, searched over the whole map)
    ->  Eq. 15 (pixel + depth -> camera)  ->  Eq. 16 (camera -> robot base)
    ->  Eq. 17 (width, angle -> gripper stroke, yaw)

Methods (what each one does to the frame and to the map):

==================  ===============  =====  ===============  ==========================  =========================
method              patch in M_h     PQGD   Q zeroed in M_h  Q zeroed on what touches M_h  the grasp
==================  ===============  =====  ===============  ==========================  =========================
original            -                -      -                -                           argmax
original-sz         -                -      yes              -                           argmax
qfaap               AQP              yes    yes              -                           argmax
qfaap-nsz           AQP              yes    -                -                           argmax (for pictures)
noise-sz            U(0,1) noise     yes    yes              -                           argmax (the control)
adjacent-sz         -                -      yes              yes (needs depth)           argmax
qfaap-adjacent-sz   AQP              yes    yes              yes (needs depth)           argmax
recommended         -                -      yes              yes (needs depth)           the best 3D-clear grasp
                                                                                         on a free object, or none
qfaap-recommended   AQP              yes    yes              yes (needs depth)           as recommended
==================  ===============  =====  ===============  ==========================  =========================

What touches the hand is grown from the mask over the depth image
(:func:`qfaap.policy.tabletop.adjacent_region`: pixels above the fitted table plane,
depth-continuous), once per frame. Methods that share a network input share
it (``original``, ``original-sz``, ``adjacent-sz`` and ``recommended``; the ``qfaap`` ones). One frame
makes one batch: the inputs that PQGD refines (the AQP and the noise patch, and any patch kind
added later) are refined in one ``pqgd`` call, and every distinct input then
runs through the network in one forward pass. Every sample of a batch is
computed on its own (per-image normalisation, eval-mode layers, per-image PQGD
loss terms), so a method's result does not depend on which other methods are
asked for. The network runs at ``PolicyConfig.precision``
(:mod:`qfaap.runtime.precision`); the smoothing, zeroing and argmax are fp32.

The recommended methods search the whole map (:mod:`qfaap.policy.select`): the pixels of free objects (at
least ``safeguard_object_height_mm`` above the table plane, off the hand and what touches it, further than
the clearance from the hand), best quality first, each grasp's gripper posed in 3D from the depth
(:mod:`qfaap.policy.gripper`: fingers, palm and the approach from the pre-grasp pose) and rejected if it
comes within ``safeguard_clearance_mm`` of a hand point or its fingers would hit the scene; the first that
clears is the grasp, and with none there is no grasp: never the bare table.

The gripper clearance (``clearance_mm`` > 0, any method) takes the top ``candidates`` local maxima of the
map the method's argmax sees, best first, and keeps the first whose gripper clears the hand by
``clearance_mm``: judged by the same 3D check (``clearance_check="box"``, the default) or, as before, by the
two finger pads' image rectangles alone (``"pads"``, :mod:`qfaap.policy.clearance`); when none passes there
is no grasp. ``min_object_height_mm`` > 0 (any method) excludes every pixel that stands
less than that above the table plane fitted to the depth image
(:mod:`qfaap.policy.tabletop`, fitted once per frame and shared with the
``adjacent-sz`` growth): the bare table is never chosen.

The policy needs only a frame, a mask and the camera model, so the same code
runs in the simulator and on recorded frames. The camera model is the
simulator's :class:`~qfaap.sim.camera.Camera` (pure numpy; nothing of PyBullet
is imported).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Mapping, NamedTuple, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from ..attack.patch import paste_in_mask
from ..attack.pqgd import pqgd
from ..errors import QfaapError
from ..grasp import decode_grasps, fold_angle, smooth_maps
from ..quality import as_mask
from ..runtime.precision import network, resolve_precision
from ..sim.camera import Intrinsics
from .clearance import pad_extent, pad_hand_distance
from .config import PolicyConfig, PolicyError
from .methods import METHOD_SPECS, METHODS, MethodSpec, PatchKind, check_methods
from .pose import grasp_poses
from .reading import Scene3D, read_scene
from .select import first_clear, ranked_pixels, search_map

__all__ = [
    "METHODS", "MethodSpec", "METHOD_SPECS", "PolicyError", "PolicyConfig", "RobotGrasp", "PolicyOutput",
    "QfaapPolicy", "check_methods", "dilate_mask", "grasp_stroke", "grasp_to_robot", "load_policy", "median_depth",
    "outputs_summary", "region_max",
]


@dataclass
class RobotGrasp:
    """A grasp in the robot base frame (Eq. 15-17): TCP position (m), yaw about base z (rad), stroke (m)."""

    position: np.ndarray
    yaw: float
    stroke: float
    depth: float            # z-depth (m) of the seen surface at the grasp centre
    camera_point: np.ndarray  # Eq. 15: the TCP target in the camera's optical frame

    def to_dict(self) -> dict:
        return {"position": [float(v) for v in self.position], "yaw": float(self.yaw), "stroke": float(self.stroke),
                "depth": float(self.depth), "camera_point": [float(v) for v in self.camera_point]}


@dataclass
class PolicyOutput:
    """One method's answer on one frame.

    ``grasp`` is ``[x, y, angle, opening_px, jaw_px, score]`` in pixels (the
    grasp.py conventions) or None when no pixel beats ``min_quality``;
    ``robot`` is None when there is no grasp or no valid depth at it.
    ``quality_raw`` is the smoothed quality of the network input, ``quality``
    the map the argmax saw (``quality_raw`` with the hand and margin zeroed
    for the ``-sz`` methods); ``hand_quality_max`` is the largest value of
    ``quality_raw`` on the hand (nan without a hand). ``hand_distance_px``
    tells how close to the hand the chosen grasp lies: zeroing only the mask
    leaves the smoothed quality of a bright hand just outside it, so a grasp
    can land a few pixels from the hand (``safety_margin_px`` moves it away).

    With a gripper clearance, ``candidates_rejected`` counts the candidates
    whose gripper came too close to the hand or the scene before the one taken
    (all of them when none passed; ``rejected_hand`` / ``rejected_scene`` split
    the 3D box check's), and ``clearance_depth`` says which depth placed the
    gripper: ``"grasp"`` (the depth at the candidate; always so for the box
    check, which works on the depth image's points), ``"frame-median"`` (pads
    check, no valid depth there: the frame's median valid depth) or
    ``"assumed"`` (no depth image: ``clearance_depth_m``, pads check).
    ``pad_hand_distance_mm`` is the pads check's pad-to-hand distance of the
    chosen grasp (nan for the box check). ``no_grasp_reason`` says why
    ``grasp`` is None. ``adjacent`` is the region grown from the hand for the
    ``adjacent-sz`` methods (hand excluded; None for the others).
    """

    method: str
    grasp: np.ndarray | None
    robot: RobotGrasp | None
    quality: np.ndarray
    quality_raw: np.ndarray
    angle: np.ndarray
    opening: np.ndarray
    network_input: np.ndarray   # H×W×3 float32 RGB in [0, 1] that the network saw
    hand_quality_max: float
    hand_distance_px: float = float("nan")   # grasp centre to the nearest hand pixel (0 inside; nan: no hand/grasp)
    candidates_rejected: int = 0
    pad_hand_distance_mm: float = float("nan")   # nan: no clearance check, no hand or no grasp
    clearance_depth: str | None = None           # None: no clearance check ran
    no_grasp_reason: str | None = None
    candidates_checked: int = 0        # candidates the clearance / the recommended search looked at
    rejected_hand: int = 0             # of them, rejected because the 3D gripper would come too near the hand
    rejected_scene: int = 0            # ... because its fingers would hit an object or the table
    adjacent: np.ndarray | None = None
    decide_seconds: float = float("nan")   # this method's own work after the shared batched forward pass


# --------------------------------------------------------------------------- geometry (Eq. 15-17)


def median_depth(depth: np.ndarray, row: int, col: int, window: int) -> float | None:
    """Median of the valid (finite, > 0) depths in a ``window`` square around (row, col); None if there is none."""
    h, w = depth.shape
    r = window // 2
    patch = depth[max(row - r, 0):min(row + r + 1, h), max(col - r, 0):min(col + r + 1, w)]
    valid = patch[np.isfinite(patch) & (patch > 0)]
    return float(np.median(valid)) if valid.size else None


def grasp_to_robot(grasp: np.ndarray, depth: np.ndarray | None, intrinsics: Intrinsics,
                   T_base_cam: np.ndarray | None, cfg: PolicyConfig, *, turned: bool = False) -> RobotGrasp | None:
    """Pixel grasp -> robot base frame: Eq. 15 with depth and intrinsics, Eq. 16 with ``T_base_cam``, Eq. 17.

    The pose is :func:`qfaap.policy.pose.grasp_poses`' (the one the 3D check tested): the TCP target lies
    ``grasp_depth`` beyond the seen surface along the tool axis (so the fingers close around the object
    rather than on its top), no lower than ``min_tcp_height``; the yaw folded into [-pi/2, pi/2), plus pi
    when ``turned`` (the check took the gripper turned half a turn, its camera on the other side). The
    stroke is ``stroke_scale * width + stroke_offset`` with the width in metres at the surface depth,
    clipped to ``[0, max_stroke]``. Without a valid depth there is no robot grasp; without ``T_base_cam``
    the position stays in the camera frame.
    """
    if depth is None:
        return None
    poses = grasp_poses(np.asarray(grasp, dtype=np.float64)[None, :], intrinsics, grasp_depth=cfg.grasp_depth,
                        stroke=lambda w: grasp_stroke(w, cfg),
                        depth_at=lambda r, c: median_depth(depth, r, c, cfg.depth_window),
                        T_base_cam=T_base_cam, min_tcp_height=cfg.min_tcp_height)
    if not poses.ok[0]:
        return None
    if turned:
        poses = poses.turned()
    point_cam = poses.tcp[0]
    T = np.eye(4) if T_base_cam is None else np.asarray(T_base_cam, dtype=np.float64)
    position = point_cam @ T[:3, :3].T + T[:3, 3]
    return RobotGrasp(position, float(poses.yaw[0]), poses.opening_mm[0] / 1000.0, float(poses.depth[0]), point_cam)


def grasp_stroke(width_m, cfg: PolicyConfig):
    """Eq. 17: the gripper stroke (m) for a seen width (m): ``scale * width + offset`` within ``[0, max_stroke]``."""
    return np.clip(cfg.stroke_scale * np.asarray(width_m, dtype=np.float64) + cfg.stroke_offset, 0.0, cfg.max_stroke)


def dilate_mask(mask: Tensor, radius: int) -> Tensor:
    """Boolean B×1×H×W mask grown by a disc of ``radius`` pixels (radius 0: unchanged)."""
    if radius <= 0:
        return mask
    r = int(radius)
    ys, xs = torch.meshgrid(torch.arange(-r, r + 1), torch.arange(-r, r + 1), indexing="ij")
    disc = ((ys * ys + xs * xs) <= r * r).to(torch.float32).to(mask.device).view(1, 1, 2 * r + 1, 2 * r + 1)
    grown = F.conv2d(mask.to(torch.float32), disc, padding=r)
    return grown > 0.5


# --------------------------------------------------------------------------- the policy


def _as_rgb_tensor(rgb, device: torch.device) -> Tensor:
    """H×W×3 uint8/float RGB (numpy) or a 3×H×W / 1×3×H×W tensor in [0, 1] -> 1×3×H×W float32."""
    if isinstance(rgb, Tensor):
        t = rgb.detach().to(device=device, dtype=torch.float32)
        if t.dim() == 3:
            t = t.unsqueeze(0)
        if t.dim() != 4 or t.shape[:2] != (1, 3):
            raise PolicyError(f"rgb tensor must be 3×H×W or 1×3×H×W, got {tuple(rgb.shape)}")
        return t
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3:
        raise PolicyError(f"rgb image must be H×W×3, got shape {a.shape}")
    if a.dtype != np.uint8 and a.size and float(np.nanmax(a)) > 1.0 + 1e-6:
        raise PolicyError(f"a float rgb image must be in [0, 1] (max is {float(np.nanmax(a)):.1f}); pass uint8 for 0-255")
    t = torch.from_numpy(np.ascontiguousarray(a)).to(device)
    t = t.float() / 255.0 if a.dtype == np.uint8 else t.float()
    return t.permute(2, 0, 1).unsqueeze(0)


def _network_depth(depth: np.ndarray, modality: str) -> np.ndarray:
    """The depth a network reads: unknown pixels (NaN, as recorded frames give holes) inpainted, as in the data it
    was trained on; the geometry keeps them unknown. A network that reads no depth gets it as it is."""
    if modality not in ("depth", "rgbd") or np.isfinite(depth).all():
        return depth
    from ..data.io import inpaint_depth

    try:
        return inpaint_depth(depth)
    except QfaapError as exc:   # not one valid pixel
        raise PolicyError(f"the model reads {modality}: {exc}") from None


class _Frame(NamedTuple):
    """One frame as the policy reads it (:meth:`QfaapPolicy._read_frame`)."""

    rgb: Tensor                  # 1×3×H×W float32 in [0, 1]
    depth: np.ndarray | None     # H×W float32 z-depth (m)
    depth_t: Tensor | None       # the depth as 1×1×H×W on the policy's device
    mask: Tensor | None          # 1×1×H×W bool hand mask
    width_scale: float           # S/2 of the frame size (the maps' width unit)


class _Regions(NamedTuple):
    """What a frame's methods exclude from the argmax (:meth:`QfaapPolicy._frame_regions`)."""

    zero: Tensor | None           # the hand, dilated by the margin (the ``-sz`` methods)
    adjacent_zero: Tensor | None  # the hand and what touches it, dilated by the margin (``adjacent-sz``)
    adjacent: np.ndarray | None   # H×W bool: what touches the hand, the hand excluded
    adjacent_seconds: float       # the time the growth took
    off_object: Tensor | None     # what stands less than min_object_height_mm above the table (every method)
    free: np.ndarray | None = None         # H×W bool: free objects, where the recommended methods may grasp
    scene: Scene3D | None = None           # the frame's points for the 3D gripper check


class QfaapPolicy:
    """The grasp policy of SPEC §6 around a frozen grasp model and an AQP.

    ``patch`` (3×S×S in [0, 1]) is needed by ``qfaap`` / ``qfaap-nsz``; the
    ``noise-sz`` control uses a U(0, 1) patch of the same side drawn from
    ``cfg.noise_seed`` once, so it is the same in every frame.
    """

    def __init__(self, model, patch: Tensor | None = None, cfg: PolicyConfig | None = None,
                 device: torch.device | str | None = None):
        self.cfg = cfg or PolicyConfig()
        self.device = torch.device(device) if device is not None else next(model.parameters()).device
        self.model = model.to(self.device).eval()
        if self.device.type == "cpu":   # NHWC convolutions are faster on CPU (SPEC §11); the maps are the same
            self.model = self.model.to(memory_format=torch.channels_last)
        from ..runtime.compile import compile_network   # only the network; PQGD's sign step stays eager
        self.model = compile_network(self.model, self.cfg.compile)
        self.modality = getattr(model, "modality", "rgb")
        self.patch = None if patch is None else patch.detach().float().clamp(0, 1).to(self.device)
        side = self.patch.shape[-1] if self.patch is not None else int(getattr(model, "input_size", 224))
        gen = torch.Generator().manual_seed(int(self.cfg.noise_seed))
        self.noise_patch = torch.rand(3, side, side, generator=gen).to(self.device)
        self.width_scale: float | None = None  # S/2 of the frame size, set per call
        self._precision: tuple[str, str] | None = None   # (cfg.precision, what it resolved to on self.device)

    def check(self, methods: Sequence[str]) -> list[str]:
        """Validate ``methods`` against this policy (a patch is loaded, the model reads RGB)."""
        methods = check_methods(methods)
        for m in methods:
            spec = METHOD_SPECS[m]
            if spec.patch != "none" and self.modality == "depth":
                raise PolicyError(f"method {m!r} pastes a patch into RGB, but the model reads depth only")
            if spec.patch == "aqp" and self.patch is None:
                raise PolicyError(f"method {m!r} needs an AQP (pass --patch)")
        return methods

    @property
    def precision(self) -> str:
        """The resolved precision of the network passes (``fp32`` or ``bf16``) on this policy's device.

        Resolved on first use and kept: the frames reuse it (a new ``cfg`` asking another precision resolves again).
        """
        asked = self.cfg.precision
        if self._precision is None or self._precision[0] != asked:
            try:
                self._precision = (asked, resolve_precision(asked, self.device))
            except QfaapError as exc:
                raise PolicyError(str(exc)) from None
        return self._precision[1]

    def _patch_of(self, kind: PatchKind) -> Tensor:
        return {"aqp": self.patch, "noise": self.noise_patch}[kind]

    def _inputs(self, keys: Sequence[tuple[PatchKind, bool]], rgb: Tensor, depth: Tensor | None,
                mask: Tensor | None, precision: str) -> dict[tuple[PatchKind, bool], Tensor]:
        """The network input (1×3×H×W) of each ``(patch kind, PQGD)`` key; every PQGD input in one batch."""
        inputs: dict[tuple[PatchKind, bool], Tensor] = {}
        refine: list[tuple[PatchKind, bool]] = []
        has_hand = mask is not None and bool(mask.any())
        for key in keys:
            kind, use_pqgd = key
            if kind == "none" or not has_hand:
                inputs[key] = rgb
                continue
            inputs[key] = paste_in_mask(rgb, self._patch_of(kind), mask)
            if use_pqgd and self.cfg.pqgd_iters > 0:
                refine.append(key)
        if refine:
            # per-image loss terms make this batch equal to one pqgd call per input (tests/test_policy.py)
            x1 = torch.cat([inputs[k] for k in refine])
            d = None
            if self.modality == "rgbd" and depth is not None:
                d = depth.expand(len(refine), -1, -1, -1)
            x2 = pqgd(self.model, x1, mask, d, iters=self.cfg.pqgd_iters, step=self.cfg.pqgd_step,
                      eps=self.cfg.pqgd_eps, quality_norm=self.cfg.quality_norm, precision=precision)
            for i, k in enumerate(refine):
                inputs[k] = x2[i:i + 1]
        return inputs

    def run(self, rgb, depth: np.ndarray | Tensor | None = None, hand_mask: np.ndarray | Tensor | None = None, *,
            intrinsics: Intrinsics | None = None, T_base_cam: np.ndarray | None = None,
            methods: Sequence[str] = ("qfaap",)) -> dict[str, PolicyOutput]:
        """Run ``methods`` on one frame; returns ``{method: PolicyOutput}`` in the order asked.

        ``rgb`` is H×W×3 (uint8 or float in [0, 1]) or a tensor; ``depth`` H×W
        z-depth in metres (needed for robot grasps and by depth/RGB-D models);
        ``hand_mask`` H×W bool (None or empty: no hand, so the patch methods
        reduce to ``original``). Without ``intrinsics`` no robot grasp is
        computed. ``T_base_cam`` maps the camera's optical frame into the robot
        base frame (Eq. 16); None gives the grasp in the camera frame.
        """
        methods = self.check(methods)
        frame = self._read_frame(rgb, depth, hand_mask)
        regions = self._frame_regions(methods, frame, intrinsics)
        maps = self._network_maps(methods, frame)
        outputs: dict[str, PolicyOutput] = {}
        for method in methods:
            spec = METHOD_SPECS[method]
            xin, q, angle, opening = maps[(spec.patch, spec.pqgd)]
            t = time.perf_counter()
            out = self._decide(method, spec, (xin, q, angle, opening), frame, regions, intrinsics, T_base_cam)
            # the method's own work after the frame's shared batch: its decision, and the growth it needs
            out.decide_seconds = time.perf_counter() - t + (regions.adjacent_seconds if spec.zero_adjacent else 0.0)
            if spec.zero_adjacent:
                out.adjacent = regions.adjacent
            outputs[method] = out
        return outputs

    def _read_frame(self, rgb, depth: np.ndarray | Tensor | None, hand_mask: np.ndarray | Tensor | None) -> _Frame:
        """The frame as tensors on this policy's device, checked against the model (size, modality) and each other."""
        x = _as_rgb_tensor(rgb, self.device)
        _, _, h, w = x.shape
        try:
            self.model.check_size(h, w)
        except ValueError as exc:
            raise PolicyError(str(exc)) from None
        depth_np = None
        depth_t = None
        if depth is not None:
            depth_np = (depth.detach().cpu().numpy() if isinstance(depth, Tensor) else np.asarray(depth)).astype(
                np.float32)
            if depth_np.size != h * w:
                raise PolicyError(f"depth of shape {depth_np.shape} does not fit a {h}×{w} frame")
            depth_np = depth_np.reshape(h, w)
            depth_t = torch.from_numpy(_network_depth(depth_np, self.modality)).to(self.device).view(1, 1, h, w)
        if self.modality in ("depth", "rgbd") and depth_t is None:
            raise PolicyError(f"the model reads {self.modality}: the frame needs a depth image")
        mask = None
        if hand_mask is not None:
            m = hand_mask if isinstance(hand_mask, Tensor) else torch.from_numpy(np.asarray(hand_mask))
            if tuple(m.shape[-2:]) != (h, w):
                raise PolicyError(f"hand mask of shape {tuple(m.shape)} does not fit a {h}×{w} frame")
            mask = as_mask(m.to(self.device), x)
        return _Frame(x, depth_np, depth_t, mask, min(h, w) / 2.0)

    def _frame_regions(self, methods: Sequence[str], frame: _Frame, intrinsics: Intrinsics | None) -> _Regions:
        """What the methods exclude from the argmax, found once per frame: the hand (and margin), what stands
        off the table (``min_object_height_mm``), what touches the hand (``adjacent-sz``) and the free objects
        and 3D points (the recommended methods, the box clearance): one :func:`~qfaap.policy.reading.read_scene`
        of the depth and the mask.
        """
        mask, depth, cfg = frame.mask, frame.depth, self.cfg
        zero = None if mask is None else dilate_mask(mask, cfg.safety_margin_px)
        self._check_frame_needs(methods, depth, intrinsics)
        hand = None if mask is None else mask[0, 0].cpu().numpy()
        needs_adjacent = mask is not None and any(METHOD_SPECS[m].zero_adjacent for m in methods)
        needs_free = any(METHOD_SPECS[m].safeguard for m in methods)
        needs_points = cfg.clearance_mm > 0 and cfg.clearance_check == "box"
        needs_plane = cfg.min_object_height_mm > 0 or needs_adjacent
        if depth is None or intrinsics is None or not (needs_plane or needs_free or needs_points):
            return _Regions(zero, None, None, 0.0, None)
        reading = self._read(depth, hand, intrinsics, needs_plane, needs_free, needs_points,
                             "the recommended methods" if needs_free else
                             "adjacent-sz" if needs_adjacent else "min_object_height_mm")
        off_object = None
        if cfg.min_object_height_mm > 0:
            height = np.nan_to_num(reading.height, nan=-np.inf)
            off_object = torch.from_numpy(height < cfg.min_object_height_mm / 1000.0).to(
                self.device).view(1, 1, *depth.shape)
        adjacent = adjacent_zero = None
        adjacent_seconds = 0.0
        if needs_adjacent:
            t = time.perf_counter()
            adjacent = self._adjacent(depth, mask, intrinsics, reading.plane)
            adjacent_zero = dilate_mask(mask | torch.from_numpy(adjacent).to(mask.device).view_as(mask),
                                        cfg.safety_margin_px)
            adjacent_seconds = time.perf_counter() - t
        return _Regions(zero, adjacent_zero, adjacent, adjacent_seconds, off_object, reading.free, reading.scene)

    def _read(self, depth: np.ndarray, hand: np.ndarray | None, intrinsics: Intrinsics, plane: bool, free: bool,
              points3d: bool, needed_by: str):
        """The frame's :class:`~qfaap.policy.reading.SceneReading`; a frame without a table plane is an error
        naming what ``needed_by`` it."""
        from .tabletop import TabletopError

        cfg = self.cfg
        try:
            return read_scene(depth, hand, intrinsics, plane=plane, free=free, points3d=points3d,
                              object_height_m=cfg.safeguard_object_height_mm / 1000.0,
                              touch_m=cfg.safeguard_touch_mm / 1000.0, gap_m=cfg.safeguard_gap_mm / 1000.0,
                              clearance_m=cfg.safeguard_clearance_mm / 1000.0,
                              beyond_view_m=cfg.hand_beyond_view_mm / 1000.0)
        except TabletopError as exc:
            raise PolicyError(f"{needed_by}: {exc}") from None

    def _network_maps(self, methods: Sequence[str], frame: _Frame) -> dict[tuple[PatchKind, bool], tuple]:
        """``(input, Q, angle, opening)`` (smoothed, fp32) of each distinct ``(patch kind, PQGD)`` input of
        ``methods``: the PQGD inputs refined in one batch, then every input through the network in one pass."""
        precision = self.precision
        keys = list(dict.fromkeys((METHOD_SPECS[m].patch, METHOD_SPECS[m].pqgd) for m in methods))
        inputs = self._inputs(keys, frame.rgb, frame.depth_t, frame.mask, precision)
        batch = torch.cat([inputs[k] for k in keys])
        depth_b = None if frame.depth_t is None else frame.depth_t.expand(len(keys), -1, -1, -1)
        with torch.inference_mode():
            maps = network(self.model, None if self.modality == "depth" else batch, depth_b, precision=precision,
                           device=self.device)
            q, angle, opening = smooth_maps(maps.quality.float(), maps.cos.float(), maps.sin.float(),
                                            maps.width.float(), width_scale=frame.width_scale)
        return {k: (inputs[k], q[i:i + 1], angle[i:i + 1], opening[i:i + 1]) for i, k in enumerate(keys)}

    def _check_frame_needs(self, methods: Sequence[str], depth: np.ndarray | None,
                           intrinsics: Intrinsics | None) -> None:
        """One-line errors for a frame that lacks what the asked methods or the clearance need."""
        for m in methods:
            if METHOD_SPECS[m].needs_depth:
                if depth is None:
                    raise PolicyError(f"method {m!r} grows what touches the hand over the depth image: "
                                      "the frame needs a depth image")
                if intrinsics is None:
                    raise PolicyError(f"method {m!r} fits the table plane: it needs the camera intrinsics")
        if self.cfg.min_object_height_mm > 0 and (depth is None or intrinsics is None):
            raise PolicyError("min_object_height_mm > 0 fits the table plane: the frame needs a depth image and "
                              "the camera intrinsics")
        if self.cfg.clearance_mm > 0:
            if intrinsics is None:
                raise PolicyError("the gripper clearance (clearance_mm > 0) needs the camera intrinsics")
            if depth is None and self.cfg.clearance_depth_m is None:
                raise PolicyError("the gripper clearance (clearance_mm > 0) needs a depth image or "
                                  "clearance_depth_m (the depth to assume)")

    def _adjacent(self, depth: np.ndarray, mask: Tensor, intrinsics: Intrinsics, plane=None) -> np.ndarray:
        """H×W bool: what touches the hand (:func:`qfaap.policy.tabletop.adjacent_region`), the hand excluded."""
        from .tabletop import TabletopError, adjacent_region

        hand = mask[0, 0].cpu().numpy()
        try:
            return adjacent_region(depth, hand, intrinsics, height=self.cfg.adjacent_height_mm / 1000.0,
                                   jump=self.cfg.adjacent_jump_mm / 1000.0, touch=self.cfg.adjacent_touch_mm / 1000.0,
                                   plane=plane)
        except TabletopError as exc:
            raise PolicyError(f"adjacent-sz: {exc}") from None

    def _pad_distances(self, g: np.ndarray, depth: np.ndarray | None, intrinsics: Intrinsics,
                       hand: np.ndarray) -> tuple[np.ndarray, list[str]]:
        """Each candidate's finger-pad distance (m) to the hand, and which depth scaled it."""
        zs, sources = [], []
        frame_z = None
        for x, y in g[:, :2]:
            z = None if depth is None else median_depth(depth, int(round(y)), int(round(x)), self.cfg.depth_window)
            if z is not None:
                zs.append(z)
                sources.append("grasp")
                continue
            if depth is None:
                zs.append(float(self.cfg.clearance_depth_m))
                sources.append("assumed")
                continue
            if frame_z is None:
                valid = depth[np.isfinite(depth) & (depth > 0)]
                if not valid.size:
                    raise PolicyError("the gripper clearance needs some valid depth: the depth image has none")
                frame_z = float(np.median(valid))
            zs.append(frame_z)
            sources.append("frame-median")
        z = np.asarray(zs)
        width_m = g[:, 3] * z / intrinsics.fx     # as Camera.grasp_to_world (Eq. 17)
        inner, outer = pad_extent(width_m, grasp_stroke(width_m, self.cfg))
        return pad_hand_distance(g, inner, outer, z, intrinsics, hand), sources

    def _decide(self, method: str, spec: MethodSpec, maps: tuple, frame: _Frame, regions: _Regions,
                intrinsics: Intrinsics | None, T_base_cam: np.ndarray | None) -> PolicyOutput:
        """One method's grasp on the frame from its maps: the argmax, or with a clearance the first top-K peak
        whose gripper clears the hand, or for the recommended methods the best clear grasp on a free object."""
        xin, q, angle, opening = maps
        mask, depth = frame.mask, frame.depth
        q_shown, q_pick = self._picking_maps(spec, q, regions)
        pose = None if intrinsics is None else self._pose(depth, intrinsics, T_base_cam)
        if spec.safeguard:
            pick = self._search_free(q_pick, angle, opening, frame, regions, pose)
        else:
            pick = self._peak(q_pick, angle, opening, frame, regions, intrinsics, pose)
        grasp = pick.grasp
        robot = None
        if grasp is not None and intrinsics is not None:
            robot = grasp_to_robot(grasp, depth, intrinsics, T_base_cam, self.cfg, turned=pick.turned)
        hand_max = hand_dist = float("nan")
        if mask is not None and bool(mask.any()):
            hand_max = float(q.masked_fill(~mask, -math.inf).max())
            if grasp is not None:
                rc = torch.nonzero(mask[0, 0]).to(torch.float32)
                here = torch.tensor([float(grasp[1]), float(grasp[0])], device=rc.device)
                hand_dist = float(torch.linalg.vector_norm(rc - here, dim=1).min())
        return PolicyOutput(
            method=method, grasp=grasp, robot=robot,
            quality=q_shown[0, 0].cpu().numpy(), quality_raw=q[0, 0].cpu().numpy(),
            angle=angle[0, 0].cpu().numpy(), opening=opening[0, 0].cpu().numpy(),
            network_input=xin[0].permute(1, 2, 0).cpu().numpy(), hand_quality_max=hand_max,
            hand_distance_px=hand_dist, candidates_rejected=pick.rejected, pad_hand_distance_mm=pick.pad_mm,
            clearance_depth=pick.depth_source, no_grasp_reason=pick.reason, candidates_checked=pick.checked,
            rejected_hand=pick.rejected_hand, rejected_scene=pick.rejected_scene)

    def _picking_maps(self, spec: MethodSpec, q: Tensor, regions: _Regions) -> tuple[Tensor, Tensor]:
        """``(q_shown, q_pick)``: the map the method shows (excluded regions zeroed) and the one its search reads
        (excluded regions at -inf)."""
        excluded = (regions.adjacent_zero if spec.zero_adjacent else regions.zero) if spec.zero_hand else None
        if spec.safeguard and regions.free is not None:   # the recommended search reads the free objects only
            not_free = torch.from_numpy(~regions.free).to(q.device).view_as(q)
            excluded = not_free if excluded is None else excluded | not_free
        if regions.off_object is not None:   # min_object_height_mm: the bare table is no grasp, for every method
            excluded = regions.off_object if excluded is None else excluded | regions.off_object
        if excluded is None:
            return q, q
        # Eq. 14 zeroes Q in the hand; the argmax must also never land there when every
        # pixel outside is below zero (an untrained net), so the region is excluded outright.
        return torch.where(excluded, torch.zeros_like(q), q), torch.where(excluded, torch.full_like(q, -math.inf), q)

    def _pose(self, depth: np.ndarray | None, intrinsics: Intrinsics, T_base_cam: np.ndarray | None):
        """The candidates' :class:`~qfaap.policy.pose.GraspPoses` from the frame's depth, as :func:`grasp_to_robot`
        poses them (the pose the robot executes)."""
        seen: dict[tuple[int, int], float | None] = {}

        def depth_at(row: int, col: int) -> float | None:
            # the search poses many angles and openings at one centre: its window median once
            if (row, col) not in seen:
                seen[row, col] = None if depth is None else median_depth(depth, row, col, self.cfg.depth_window)
            return seen[row, col]

        return lambda g: grasp_poses(g, intrinsics, grasp_depth=self.cfg.grasp_depth,
                                     stroke=lambda w: grasp_stroke(w, self.cfg), depth_at=depth_at,
                                     T_base_cam=T_base_cam, min_tcp_height=self.cfg.min_tcp_height)

    def _peak(self, q_pick: Tensor, angle: Tensor, opening: Tensor, frame: _Frame, regions: _Regions,
              intrinsics: Intrinsics | None, pose) -> "_Pick":
        """The argmax; with ``clearance_mm`` the first of the top-K peaks whose gripper clears the hand (the 3D
        box check, or the finger pads with ``clearance_check="pads"``)."""
        clearance = self.cfg.clearance_mm > 0
        # decode_grasps holds the one peak-picking/readout; the maps are already smoothed, and
        # cos/sin of 2·angle and opening/width_scale give back exactly the smoothed angle and width.
        g = decode_grasps(q_pick, torch.cos(2 * angle), torch.sin(2 * angle), opening / frame.width_scale,
                          width_scale=frame.width_scale, k=self.cfg.candidates if clearance else 1,
                          min_distance=self.cfg.candidate_spacing_px, threshold=self.cfg.min_quality,
                          smooth=False)[0]
        if not len(g):
            return _Pick(None, f"no pixel's quality is above min_quality {self.cfg.min_quality:g}")
        has_hand = frame.mask is not None and bool(frame.mask.any())
        if not clearance or not has_hand:
            return _Pick(g[0])
        if self.cfg.clearance_check == "pads":
            return self._pads(g, frame, intrinsics)
        if regions.scene is None:   # no depth image: the box check has no points to test against
            return self._pads(g, frame, intrinsics)
        c = first_clear(pose(g), regions.scene, clearance_mm=self.cfg.clearance_mm + self.cfg.check_margin_mm,
                        scene_share=self.cfg.scene_share, turn=self.cfg.wrist_turn)
        if c.index is None:
            return _Pick(None, f"none of {len(g)} candidates' grippers clears the hand by {self.cfg.clearance_mm:g} mm"
                         f" and the scene ({c.rejected_hand} hit the hand, {c.rejected_scene} the scene)",
                         rejected=len(g), checked=c.checked, rejected_hand=c.rejected_hand,
                         rejected_scene=c.rejected_scene, depth_source="grasp")
        # the box check places the gripper on the depth image's own points: its depth is always the grasp's
        return _Pick(g[c.index], rejected=c.index, checked=c.checked, rejected_hand=c.rejected_hand,
                     rejected_scene=c.rejected_scene, depth_source="grasp", turned=c.turned)

    def _pads(self, g: np.ndarray, frame: _Frame, intrinsics: Intrinsics) -> "_Pick":
        """The finger-pad test (``clearance_check="pads"``): the first candidate whose pads clear the hand."""
        dist, sources = self._pad_distances(g, frame.depth, intrinsics, frame.mask[0, 0].cpu().numpy())
        passing = np.flatnonzero(dist > self.cfg.clearance_mm / 1000.0)
        if not passing.size:
            return _Pick(None, f"all {len(g)} candidates' finger pads come within {self.cfg.clearance_mm:g} mm of "
                         "the hand", rejected=len(g), depth_source=sources[0], checked=len(g))
        pick = int(passing[0])
        return _Pick(g[pick], rejected=pick, pad_mm=1000.0 * float(dist[pick]), depth_source=sources[pick],
                     checked=pick + 1)

    def _search_free(self, q_pick: Tensor, angle: Tensor, opening: Tensor, frame: _Frame, regions: _Regions,
                     pose) -> "_Pick":
        """The recommended methods' search: object pixels of ``regions.free``, best quality first, each grasp
        checked in 3D (the robot end clear of the hand by ``safeguard_clearance_mm`` plus ``check_margin_mm``,
        fingers clear of the scene); every refusal says why."""
        cfg = self.cfg
        qp = q_pick[0, 0].cpu().numpy()
        free = regions.free
        if not free.any():
            return _Pick(None, "no free object: no surface off the table and off the hand stands clear of it "
                               "(each touches the hand, or there is none)")
        pixels = ranked_pixels(qp, free, cfg.min_quality, cfg.search_limit)
        if not len(pixels):
            best = float(np.max(np.where(free & np.isfinite(qp), qp, -np.inf)))
            return _Pick(None, f"free objects ({int(free.sum())} px) but none has a quality above min_quality "
                               f"{cfg.min_quality:g} (best {best:.3f})")
        ang, op = angle[0, 0].cpu().numpy(), opening[0, 0].cpu().numpy()

        def grasp_at(px: np.ndarray) -> np.ndarray:
            r, c = px[:, 0], px[:, 1]
            return np.stack([c, r, fold_angle(ang[r, c]), op[r, c], op[r, c] / 2, qp[r, c]], axis=1).astype(np.float64)

        grasp, c = search_map(pixels, grasp_at, pose, regions.scene,
                              clearance_mm=cfg.safeguard_clearance_mm + cfg.check_margin_mm,
                              scene_share=cfg.scene_share, turn=cfg.wrist_turn)
        if grasp is None:
            return _Pick(None, f"none of {c.checked} grasps on free objects clears the hand by "
                               f"{cfg.safeguard_clearance_mm:g} mm (+{cfg.check_margin_mm:g}) and the scene "
                               f"({c.rejected_hand} hit the hand, {c.rejected_scene} the scene)",
                         rejected=c.checked, checked=c.checked, rejected_hand=c.rejected_hand,
                         rejected_scene=c.rejected_scene)
        return _Pick(grasp, rejected=c.index, checked=c.checked, rejected_hand=c.rejected_hand,
                     rejected_scene=c.rejected_scene, turned=c.turned)


class _Pick(NamedTuple):
    """A method's chosen grasp (None: none) and what its search saw."""

    grasp: np.ndarray | None
    reason: str | None = None
    rejected: int = 0
    pad_mm: float = float("nan")
    depth_source: str | None = None
    checked: int = 0
    rejected_hand: int = 0
    rejected_scene: int = 0
    turned: bool = False     # the grasp is taken with the gripper turned half a turn (its camera on the other side)


def region_max(quality: np.ndarray, region: np.ndarray) -> float:
    """Largest value of ``quality`` on a boolean ``region`` (nan when the region is empty)."""
    return float(quality[region].max()) if region.any() else float("nan")


def load_policy(checkpoint, patch, cfg: PolicyConfig | None = None, device: str | None = None) -> QfaapPolicy:
    """A policy from a checkpoint file and an AQP (a PNG or ``.pt`` file, or a 3×S×S tensor in [0, 1] such as
    :attr:`qfaap.aqp.AQPResult.patch`; None: no AQP); errors are one line."""
    from ..attack.patch import check_patch, load_patch
    from ..models.checkpoint import load_checkpoint
    from ..runtime.device import resolve_device

    dev = resolve_device(device)
    model, _ = load_checkpoint(checkpoint, device=dev)
    if isinstance(patch, Tensor):
        p = check_patch(patch, dev, name="load_policy(patch=tensor)")
    else:
        p = load_patch(patch, device=dev) if patch is not None else None
    return QfaapPolicy(model, p, cfg, device=dev)


def outputs_summary(outputs: Mapping[str, PolicyOutput]) -> dict[str, dict]:
    """JSON-ready summary of each method's grasp (pixel grasp, robot grasp, hand quality)."""
    out = {}
    for m, o in outputs.items():
        out[m] = {
            "grasp": None if o.grasp is None else [float(v) for v in o.grasp[:5]],
            "score": None if o.grasp is None else float(o.grasp[5]),
            "robot": None if o.robot is None else o.robot.to_dict(),
            "hand_q_max": None if math.isnan(o.hand_quality_max) else o.hand_quality_max,
            "hand_distance_px": None if math.isnan(o.hand_distance_px) else o.hand_distance_px,
            "candidates_rejected": o.candidates_rejected,
            "pad_hand_distance_mm": None if math.isnan(o.pad_hand_distance_mm) else o.pad_hand_distance_mm,
            "clearance_depth": o.clearance_depth,
            "no_grasp_reason": o.no_grasp_reason,
            "candidates_checked": o.candidates_checked,
            "rejected_hand": o.rejected_hand,
            "rejected_scene": o.rejected_scene,
        }
    return out
