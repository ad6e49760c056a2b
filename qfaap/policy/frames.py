"""The QFAAP policy on recorded frames (``qfaap run-frames``): the frame loop and, at its edge, files and videos.

For a user with a camera and no robot. The loop, :func:`policy_frames`, works
on frames in memory: each frame is centre-cropped (or resized) to the model's
input size (:func:`fit_frame`, which also carries the camera model along), the
hand is segmented (skin colour or an ONNX model), every method runs, and a
:class:`FrameResult` comes back with each method's grasp. :func:`run_frames`
puts the files around it: it reads a video file or an image folder
(:func:`read_frames`) with optional depth images (:func:`read_depth`) and a
camera pose (:func:`read_pose`), and writes the frames with each method's
quality map and chosen grasp (a video for a video input, one image per frame
for a folder), ``grasps.jsonl`` with each method's grasp in pixels and, given
depth, in the camera (or, with ``camera_pose``, the robot) frame, and
``config.yaml`` (the resolved settings, with the ``precision`` that ran)::

    from qfaap.policy.frames import fit_frame, policy_frames
    from qfaap.policy import load_policy
    policy = load_policy("model.pt", "aqp.png")
    for r in policy_frames(policy, [("f0", rgb, None)], methods=["original", "qfaap"]):
        r.outputs["qfaap"].grasp

Nothing here imports torch at module level, so :class:`RunFramesConfig` loads for ``qfaap --help``.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Literal, Mapping, Sequence

from ..config import checkpoint_field, device_field, patch_field
from ..errors import ConfigError, DatasetError, short_repr
from ..runtime.precision import check_precision
from ..sim.segment import HandSegmenter
from .config import PolicyConfig, policy_field, policy_settings
from .person import FRAME_SEGMENTERS, make_frame_segmenter

Log = Callable[[str], None]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
DEPTH_SUFFIXES = (".npy", ".tiff", ".tif", ".png", ".exr")
SEGMENTERS = FRAME_SEGMENTERS   # run-frames: real frames have no segmentation buffer (qfaap.policy.person)
CROPS = ("center", "resize")


@dataclass
class RunFramesConfig:
    """``qfaap run-frames`` settings; every field is a YAML key and a ``--flag``."""

    checkpoint: str = checkpoint_field()
    patch: str | None = patch_field(None, "AQP image (.png) or tensor (.pt); needed by qfaap*")
    input: str = field(default="", metadata={"help": "a video file or a folder of images"})
    depth: str | None = field(default=None, metadata={
        "help": "folder of depth images aligned to colour and of its size, one per frame: the same stem, or else "
                "the same trailing frame number (color_000036.jpg: aligned_depth_to_color_000036.npy; video "
                "frames: 000000, 000001, ...); .npy, .png, .tif; 0 and NaN are holes (unknown depth)"})
    depth_scale: float | None = field(default=None, metadata={
        "help": "metres per depth unit, for every depth format .npy included (default: 0.001 for integer data, "
                "as 16-bit PNG in mm; 1 for float data, as float .npy / .tif in m; a float .npy in mm: 0.001)"})
    out: str = field(default="", metadata={"help": "output folder"})
    methods: list[str] = field(default_factory=lambda: ["original", "qfaap"], metadata={
        "help": "methods: original, original-sz, qfaap, qfaap-nsz, noise-sz, adjacent-sz, qfaap-adjacent-sz, "
                "recommended, qfaap-recommended (the last four need --depth)"})
    segmenter: str = field(default="person", metadata={
        "help": "hand segmenter: person (the person reaching in, from depth and the fitted table, colour as a hint; "
                "colour alone on frames without depth), skin (skin colour only) or onnx"})
    onnx_model: str | None = field(default=None, metadata={"help": "ONNX hand-segmentation model (--segmenter onnx)"})
    # the policy's settings: one definition each, in qfaap.policy.config (defaults and help from PolicyConfig)
    pqgd_iters: int = policy_field("pqgd_iters")
    safety_margin_px: int = policy_field("safety_margin_px")
    min_quality: float = policy_field("min_quality")
    grasp_depth: float = policy_field("grasp_depth")
    clearance_mm: float = policy_field("clearance_mm")
    clearance_check: Literal["box", "pads"] = policy_field("clearance_check")
    candidates: int = policy_field("candidates")
    candidate_spacing_px: int = policy_field("candidate_spacing_px")
    clearance_depth_m: float | None = policy_field("clearance_depth_m")
    adjacent_height_mm: float = policy_field("adjacent_height_mm")
    adjacent_jump_mm: float = policy_field("adjacent_jump_mm")
    adjacent_touch_mm: float = policy_field("adjacent_touch_mm")
    min_object_height_mm: float = policy_field("min_object_height_mm")
    safeguard_clearance_mm: float = policy_field("safeguard_clearance_mm")
    safeguard_object_height_mm: float = policy_field("safeguard_object_height_mm")
    safeguard_touch_mm: float = policy_field("safeguard_touch_mm")
    safeguard_gap_mm: float = policy_field("safeguard_gap_mm")
    check_margin_mm: float = policy_field("check_margin_mm")
    hand_beyond_view_mm: float = policy_field("hand_beyond_view_mm")
    scene_share: float = policy_field("scene_share")
    search_limit: int = policy_field("search_limit")
    wrist_turn: bool = policy_field("wrist_turn")
    crop: str = field(default="center", metadata={
        "help": "center: centre crop to the model size (as the reference robot loop); resize: whole frame"})
    intrinsics: str | None = field(default=None, metadata={
        "help": "camera intrinsics of the recorded frames, JSON or YAML: fx, fy, cx, cy (and width, height: "
                "else any size), or a RealSense 'color:' block with fx, fy, ppx, ppy; each of --fx --fy --cx --cy "
                "given beside it replaces the file's value"})
    fx: float | None = field(default=None, metadata={
        "help": "focal length x of the recorded frames (px; default 612, the D435 colour stream, or --intrinsics')"})
    fy: float | None = field(default=None, metadata={"help": "focal length y (default fx, or --intrinsics')"})
    cx: float | None = field(default=None, metadata={
        "help": "principal point x (default the frame centre, or --intrinsics')"})
    cy: float | None = field(default=None, metadata={
        "help": "principal point y (default the frame centre, or --intrinsics')"})
    roi: list[int] | None = field(default=None, metadata={
        "metavar": "PX", "help": "X Y W H: the workspace rectangle in the recorded frame's pixels; the policy sees "
                                 "only it, then --crop fits it to the model (default: the whole frame)"})
    camera_pose: str | None = field(default=None, metadata={
        "help": "4x4 robot-base-from-camera transform (.npy, or text with 16 numbers) for robot-frame grasps; or "
                "'table' (needs --depth): each frame's table plane fitted from the depth gives a base frame on the "
                "table (z its normal, x the image's x; z = height above the table), so the gripper approaches "
                "along the table's normal and the 3D check poses it so (default: the camera looks straight down, "
                "grasps in the camera frame)"})
    every: int = field(default=1, metadata={"help": "use every N-th frame"})
    max_frames: int = field(default=0, metadata={"help": "stop after this many frames (0: all)"})
    fps: float | None = field(default=None, metadata={"help": "output video frame rate (default the input's)"})
    device: str = device_field()
    precision: str = policy_field("precision")
    compile: bool = policy_field("compile")


def policy_config_of(cfg: RunFramesConfig):
    """The :class:`~qfaap.policy.PolicyConfig` of a run-frames config (its policy fields, the rest default)."""
    return PolicyConfig(**policy_settings(cfg))


# ----------------------------------------------------------------------------- files (the edge)


def read_frames(path: str | os.PathLike, every: int = 1, max_frames: int = 0
                ) -> tuple[Iterator[tuple[str, Any]], float | None, bool]:
    """``(iterator of (stem, RGB uint8 H×W×3), input fps or None, is_video)`` of a video file or an image folder.

    Images are read in name order and keep their stems; video frames are
    named by their index (``000000``, ...). ``every``: every N-th frame;
    ``max_frames``: stop after this many (0: all).
    """
    import cv2

    path = Path(path)
    if not path.exists():
        raise ConfigError(f"input not found: {path}")
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise ConfigError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {path}")
        files = files[::every][:max_frames or None]

        def gen_images():
            from ..data.io import read_rgb

            for f in files:
                yield f.stem, read_rgb(f)

        return gen_images(), None, False
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ConfigError(f"cannot open video {path} (not a video file, or a codec OpenCV lacks)")
    ok, first = cap.read()
    if not ok:
        cap.release()
        raise ConfigError(f"cannot read any frame from video {path}")
    fps = cap.get(cv2.CAP_PROP_FPS) or None

    def gen_video():
        frame, index, n = first, 0, 0
        try:
            while frame is not None:
                if index % every == 0:
                    yield f"{index:06d}", cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                    n += 1
                    if max_frames and n >= max_frames:
                        return
                ok, frame = cap.read()
                frame = frame if ok else None
                index += 1
        finally:
            cap.release()

    return gen_video(), fps, True


class DepthFolder:
    """A folder of depth files and which one is a frame's: the same stem with a depth suffix, or else the one
    depth file whose stem ends in the same frame number (``color_000036.jpg``: ``depth_000036.png``,
    ``aligned_depth_to_color_000036.npy``, as RealSense recorders name them). In ``colour_folder`` itself
    (the frames' own folder) only files that are no colour image (``.npy``, ``.tif``, ``.exr``) are depth.
    The folder is listed once."""

    def __init__(self, folder: str | os.PathLike, colour_folder: str | os.PathLike | None = None):
        self.folder = Path(folder)
        self.beside = colour_folder is not None and self.folder.resolve() == Path(colour_folder).resolve()
        self.suffixes = tuple(s for s in DEPTH_SUFFIXES if not (self.beside and s in IMAGE_SUFFIXES))
        self._numbered: dict[int, list[Path]] | None = None

    def find(self, stem: str) -> Path | None:
        """The depth file of frame ``stem``, or None; two files of its frame number are an error naming both."""
        for suffix in self.suffixes:
            p = self.folder / f"{stem}{suffix}"
            if p.is_file():
                return p
        number = _frame_number(stem)
        if number is None:
            return None
        if self._numbered is None:
            self._numbered = {}
            for p in sorted(self.folder.iterdir()):
                if p.suffix.lower() in self.suffixes and _frame_number(p.stem) is not None and p.is_file():
                    self._numbered.setdefault(_frame_number(p.stem), []).append(p)
        found = self._numbered.get(number, [])
        if len(found) > 1:
            raise ConfigError(f"frame {stem}: {len(found)} depth files of frame number {number} in {self.folder} "
                              f"({', '.join(p.name for p in found[:3])}); keep one, or name it {stem}.npy")
        return found[0] if found else None


def _frame_number(stem: str) -> int | None:
    """The number a file stem ends in (``color_000036`` -> 36), or None."""
    digits = len(stem) - len(stem.rstrip("0123456789"))
    return int(stem[-digits:][-18:]) if digits else None   # the last 18 digits: a frame number, never a huge int


def load_depth(path: str | os.PathLike, scale: float | None = None):
    """A depth file as H×W float32 metres, holes (0, negative, NaN) as NaN: unknown, never a guess.

    ``scale`` is metres per depth unit for every format, ``.npy`` included; without it integer data
    (16-bit PNG, integer ``.npy``) is millimetres and float data (``.npy``, float TIFF) metres. An 8-bit
    image without ``scale`` is refused: it is a picture of depth, not a measurement.
    """
    import numpy as np

    from ..data.io import depth_holes, read_image
    from ..fileio import read_npy

    p = Path(path)
    if p.suffix.lower() == ".npy":
        raw = read_npy(p, "depth", DatasetError)
    else:
        raw = read_image(p, "depth image")   # raw dtype: integer images are millimetres
        if raw.ndim == 3:
            raw = raw[..., 0]
    if raw.ndim != 2 or not raw.size:
        raise DatasetError(f"depth {p} must be one channel H×W, got shape {raw.shape}")
    if scale is None and raw.dtype == np.uint8:
        raise DatasetError(f"depth {p} is 8-bit, a picture of depth rather than a measurement: use 16-bit PNG "
                           "(mm), .npy or float TIFF, or say its units with --depth-scale")
    s = scale if scale is not None else (0.001 if np.issubdtype(raw.dtype, np.integer) else 1.0)
    depth = raw.astype(np.float32) * np.float32(s)
    depth[depth_holes(depth)] = np.nan
    return depth


def read_depth(folder: str | os.PathLike | None, stem: str, scale: float | None = None):
    """Frame ``stem``'s depth in ``folder`` (:class:`DepthFolder`, :func:`load_depth`: metres, holes NaN), or
    None when ``folder`` is None or has no file for it."""
    if folder is None:
        return None
    p = DepthFolder(folder).find(stem)
    return None if p is None else load_depth(p, scale)


def read_pose(path: str | os.PathLike | None):
    """A 4×4 robot-base-from-camera transform from ``.npy`` or a text file of 16 numbers (None stays None)."""
    import numpy as np

    from ..fileio import read_npy

    if path is None:
        return None
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"camera pose file not found: {p}")
    if p.suffix == ".npy":
        T = read_npy(p, "camera pose", ConfigError)
    else:
        try:
            T = np.array(p.read_text().replace(",", " ").replace("[", " ").replace("]", " ").split(),
                         dtype=np.float64)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"cannot read camera pose {p}: {exc}") from None
    T = np.asarray(T, dtype=np.float64).reshape(-1)
    if T.size != 16:
        raise ConfigError(f"camera pose {p} must hold a 4x4 matrix (16 numbers), got {T.size}")
    if not np.isfinite(T).all():
        raise ConfigError(f"camera pose {p} holds a NaN or infinite number")
    return T.reshape(4, 4)


_INTRINSICS_FORMS = "an intrinsics file holds fx, fy, cx, cy, or a RealSense 'color:' block with fx, fy, ppx, ppy"


def read_intrinsics(path: str | os.PathLike):
    """The camera intrinsics in a JSON or YAML file, as a :class:`qfaap.sim.camera.Intrinsics`.

    The file holds ``fx, fy, cx, cy`` at its top level (``ppx``, ``ppy`` also name the principal point), or a
    RealSense-style ``color:`` block with ``fx, fy, ppx, ppy``; ``width`` and ``height`` beside them are
    optional (absent: 0, frames of any size). Anything else is a :class:`ConfigError` naming the file and
    the missing or bad key; focal lengths must be finite and positive.
    """
    from ..sim.camera import Intrinsics

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"intrinsics file not found: {p}")
    data = _read_mapping(p)
    block, where = data, ""
    if "fx" not in data and isinstance(data.get("color"), dict):
        block, where = data["color"], " in its 'color:' block"

    def number(*keys: str, positive: bool = False) -> float:
        key = next((k for k in keys if k in block), None)
        if key is None:
            raise ConfigError(f"{p}: no {keys[0]!r}{where} ({_INTRINSICS_FORMS})")
        value = _as_number(block[key])
        if value is None or not math.isfinite(value) or (positive and value <= 0):
            raise ConfigError(f"{p}: bad {key!r}{where} = {short_repr(block[key])} (a finite number"
                              f"{' > 0' if positive else ''}, in pixels)")
        return value

    size = [0, 0]
    for i, key in enumerate(("width", "height")):
        if key in block:
            value = _as_number(block[key])
            if value is None or not value.is_integer() or value < 1:
                raise ConfigError(f"{p}: bad {key!r}{where} = {short_repr(block[key])} (a whole number of pixels)")
            size[i] = int(value)
    if (size[0] == 0) != (size[1] == 0):
        raise ConfigError(f"{p}: {'width' if size[0] else 'height'}{where} without "
                          f"{'height' if size[0] else 'width'} (give both, or neither for frames of any size)")
    return Intrinsics(size[0], size[1], number("fx", positive=True), number("fy", positive=True),
                      number("cx", "ppx"), number("cy", "ppy"))


def _as_number(value: Any) -> float | None:
    """A file's number as a float (a numeric string too: YAML 1.1 reads ``6e2`` as one), else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        return None
    try:
        return float(value)
    except (ValueError, OverflowError):
        return None


def _read_mapping(p: Path) -> dict:
    """A JSON (``.json``) or YAML file's top-level mapping; anything else is a ConfigError naming the file."""
    from ..config import read_yaml
    from ..fileio import read_json_object

    if p.suffix.lower() == ".json":
        return read_json_object(p, ConfigError, _INTRINSICS_FORMS)
    data = read_yaml(p)   # yaml.safe_load; its errors name the file
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: must hold a mapping of keys to values ({_INTRINSICS_FORMS})")
    return data


# ----------------------------------------------------------------------------- the frame loop

D435_FX = 612.0   # the default focal length (px): the D435 colour stream at 640×480


def frame_intrinsics(width: int, height: int, intrinsics=None, *, fx: float | None = None,
                     fy: float | None = None, cx: float | None = None, cy: float | None = None):
    """The camera model of a recorded ``width``×``height`` frame: ``intrinsics`` (e.g. :func:`read_intrinsics`'s;
    a size of 0 fits any frame) with each of ``fx, fy, cx, cy`` that is given replacing its value; without
    ``intrinsics``, ``fx`` defaults to 612 px, ``fy`` to ``fx`` and the principal point to the frame centre."""
    from ..sim.camera import Intrinsics

    check_frame_size(intrinsics, width, height, "the intrinsics")
    if intrinsics is not None:
        base = (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy)
    else:
        f = fx if fx is not None else D435_FX
        base = (f, f, (width - 1) / 2.0, (height - 1) / 2.0)
    given = (fx, fy, cx, cy)
    return Intrinsics(int(width), int(height), *(float(g if g is not None else b) for g, b in zip(given, base)))


def check_frame_size(intrinsics, width: int, height: int, source: str, stem: str = "") -> None:
    """A ConfigError naming ``source`` when ``intrinsics`` are for frames of another size than ``width``×``height``."""
    if intrinsics is not None and intrinsics.width and (intrinsics.width, intrinsics.height) != (width, height):
        raise ConfigError(f"{source}: for {intrinsics.width}×{intrinsics.height} frames, but frame"
                          f"{' ' + stem if stem else ''} is {width}×{height} (intrinsics hold for one image size)")


@dataclass(frozen=True)
class FrameMap:
    """How a recorded frame is fitted to the model (:func:`fit_map`), and back.

    The rectangle ``roi`` ``(x, y, w, h)`` is cut from the frame, resized to ``scaled`` ``(w, h)``, and the
    ``size``×``size`` square at ``offset`` ``(left, top)`` of it is what the model sees. Pixel centres are
    at integers, so a resize by ``s`` maps ``u`` to ``(u + 0.5) * s - 0.5``.
    """

    roi: tuple[int, int, int, int]
    scaled: tuple[int, int]
    offset: tuple[int, int]
    size: int

    @property
    def scale(self) -> tuple[float, float]:
        """``(sx, sy)``: model pixels per recorded pixel along x and y."""
        return self.scaled[0] / self.roi[2], self.scaled[1] / self.roi[3]

    def fit(self, image, nearest: bool = False):
        """``image`` (the recorded frame, H×W or H×W×C) as the model sees it; ``nearest`` for depth (no blend
        across a depth edge or a hole)."""
        import cv2

        x, y, w, h = self.roi
        out = image[y:y + h, x:x + w]
        if self.scaled != (w, h):
            how = cv2.INTER_NEAREST if nearest else cv2.INTER_AREA if self.scaled[0] < w else cv2.INTER_LINEAR
            out = cv2.resize(out, self.scaled, interpolation=how)
        left, top = self.offset
        return out[top:top + self.size, left:left + self.size]

    def intrinsics(self, camera):
        """The fitted frame's :class:`~qfaap.sim.camera.Intrinsics` from the recorded frame's ``camera``: the
        principal point moved by the cut, the focal lengths and the principal point scaled by the resize."""
        from ..sim.camera import Intrinsics

        (sx, sy), (x, y, _, _), (left, top) = self.scale, self.roi, self.offset
        return Intrinsics(self.size, self.size, camera.fx * sx, camera.fy * sy,
                          (camera.cx - x + 0.5) * sx - 0.5 - left, (camera.cy - y + 0.5) * sy - 0.5 - top)

    def to_frame(self, u, v) -> tuple[float, float]:
        """A model pixel ``(u, v)`` (column, row) in the recorded frame's pixels."""
        (sx, sy), (x, y, _, _), (left, top) = self.scale, self.roi, self.offset
        return (u + left + 0.5) / sx - 0.5 + x, (v + top + 0.5) / sy - 0.5 + y

    def grasp_to_frame(self, grasp):
        """A model-frame grasp ``[x, y, angle, opening_px, jaw_px, ...]`` as ``[x, y, angle, opening_px, jaw_px]``
        in the recorded frame's pixels: the centre mapped back, the closing direction ``(cos a, -sin a)`` and
        the jaw across it unscaled per axis (a resize that is not square changes both angle and lengths)."""
        import numpy as np

        from ..grasp import fold_angle

        sx, sy = self.scale
        gx, gy, a, opening, jaw = (float(v) for v in grasp[:5])
        c, s = math.cos(a), math.sin(a)
        u, v = self.to_frame(gx, gy)
        return np.array([u, v, float(fold_angle(math.atan2(s / sy, c / sx))), opening * math.hypot(c / sx, s / sy),
                         jaw * math.hypot(s / sx, c / sy)])


def fit_map(width: int, height: int, size: int, mode: str = "center",
            roi: Sequence[int] | None = None) -> FrameMap:
    """The :class:`FrameMap` of a ``width``×``height`` frame fitted to ``size``: ``roi`` ``(x, y, w, h)`` (default
    the whole frame) cut out, then ``center`` takes its centre square (a region smaller than ``size`` is
    scaled up first) and ``resize`` squeezes all of it. A ROI outside the frame is a ConfigError."""
    if mode not in CROPS:
        raise ConfigError(f"unknown --crop {mode!r}; use center or resize")
    x, y, w, h = (int(v) for v in roi) if roi is not None else (0, 0, int(width), int(height))
    if w < 1 or h < 1 or x < 0 or y < 0 or x + w > width or y + h > height:
        raise ConfigError(f"--roi {x} {y} {w} {h} does not lie inside the {width}×{height} frame (X Y: its top-left "
                          "corner, W H: its size, > 0, in the recorded frame's pixels)")
    if mode == "resize":
        return FrameMap((x, y, w, h), (size, size), (0, 0), size)
    s = max(1.0, size / min(h, w))   # a region smaller than the model input is scaled up first
    scaled = (int(round(w * s)), int(round(h * s))) if s > 1.0 else (w, h)
    return FrameMap((x, y, w, h), scaled, ((scaled[0] - size) // 2, (scaled[1] - size) // 2), size)


def fit_frame(rgb, depth, size: int, mode: str = "center", *, fx: float | None = None, fy: float | None = None,
              cx: float | None = None, cy: float | None = None, roi: Sequence[int] | None = None):
    """Crop or resize a frame (and its depth, of the same size) to ``size``×``size``; returns
    ``(rgb, depth, intrinsics)``.

    :func:`fit_map` says how (``roi``, then ``center`` or ``resize``); the intrinsics of the recorded frame
    (:func:`frame_intrinsics`: ``fx`` default 612, ``fy`` default ``fx``, principal point default the frame
    centre) follow the cut and the scaling, so grasps come out in the recording camera's frame.
    """
    h, w = rgb.shape[:2]
    check_depth_size(depth, w, h, "the depth")
    fmap = fit_map(w, h, size, mode, roi)
    return (fmap.fit(rgb), None if depth is None else fmap.fit(depth, nearest=True),
            fmap.intrinsics(frame_intrinsics(w, h, fx=fx, fy=fy, cx=cx, cy=cy)))


def check_depth_size(depth, width: int, height: int, source: str, stem: str = "") -> None:
    """A ConfigError naming ``source`` when ``depth`` is not ``height``×``width`` (it must be aligned to colour)."""
    if depth is not None and tuple(depth.shape) != (height, width):
        size = "×".join(map(str, depth.shape[::-1]))
        raise ConfigError(f"{source}: {size} px, but its colour frame{' ' + stem if stem else ''} is {width}×{height}"
                          " px (depth must be aligned to the colour frame, at its size)")


def table_pose(depth, intrinsics, hand, stem: str):
    """``T_base_cam`` of a base frame on the table fitted to a frame's ``depth`` (the ``hand`` left out;
    :func:`qfaap.policy.pose.camera_pose_from_plane`): ``--camera-pose table``."""
    from .pose import camera_pose_from_plane
    from .tabletop import TabletopError, fit_table_plane

    if depth is None:
        raise ConfigError(f"frame {stem} has no depth: --camera-pose table fits the table plane to it")
    try:
        return camera_pose_from_plane(fit_table_plane(depth, intrinsics, exclude=hand))
    except TabletopError as exc:
        raise ConfigError(f"frame {stem}: --camera-pose table: {exc}") from None


@dataclass
class FrameResult:
    """One frame through the policy: the frame as the model saw it, the hand mask and each method's output."""

    stem: str
    rgb: Any                 # size×size×3 uint8 (cropped or resized)
    depth: Any               # size×size metres (NaN: unknown), or None
    mask: Any                # size×size bool: the segmented hand
    intrinsics: Any          # qfaap.sim.camera.Intrinsics of the fitted frame
    outputs: Mapping[str, Any]   # method -> qfaap.policy.PolicyOutput
    seconds: float           # the policy's time on this frame (all methods)
    grasp_frame: str = "camera"    # the frame of the grasp positions: camera, robot (a camera pose) or table
    T_base_cam: Any = None         # the 4×4 that frame is (None: the camera frame)
    frame_map: FrameMap | None = None   # how the recorded frame was fitted (grasps back in its pixels)

    def record(self) -> dict[str, Any]:
        """The frame's ``grasps.jsonl`` line; ``grasp_original`` is each grasp in the recorded frame's pixels."""
        from .grasp_policy import outputs_summary

        methods = outputs_summary(self.outputs)
        if self.frame_map is not None:
            for m, o in self.outputs.items():
                methods[m]["grasp_original"] = None if o.grasp is None else [
                    float(v) for v in self.frame_map.grasp_to_frame(o.grasp)]
        rec = {"key": self.stem, "frame": self.stem, "hand_pixels": int(self.mask.sum()),
               "has_depth": self.depth is not None, "frame_of_grasp": self.grasp_frame, "methods": methods}
        if self.grasp_frame == "table":   # fitted per frame: the record carries it
            rec["T_base_cam"] = [[float(v) for v in row] for row in self.T_base_cam]
        return rec

    def figure(self):
        """The frame with each method's quality map and chosen grasp (uint8 RGB)."""
        from .figures import methods_figure

        return methods_figure(self.rgb, self.mask, self.outputs, title_rows=[f"frame {self.stem}"])

    def line(self) -> str:
        """One line: the hand's size and each method's grasp (what ``qfaap run-frames`` prints per frame)."""
        labels = ", ".join(
            f"{m}: " + (f"none ({o.no_grasp_reason})" if o.grasp is None
                        else f"({o.grasp[0]:.0f},{o.grasp[1]:.0f}) q={o.grasp[5]:.2f}")
            for m, o in self.outputs.items())
        return f"frame {self.stem}: hand {int(self.mask.sum())} px; {labels}"


def policy_frames(policy, frames: Iterable[tuple[str, Any, Any]], *, methods: Sequence[str] = ("original", "qfaap"),
                  segmenter=None, crop: str = "center", fx: float | None = None, fy: float | None = None,
                  cx: float | None = None, cy: float | None = None, intrinsics=None,
                  roi: Sequence[int] | None = None, T_base_cam=None) -> Iterator[FrameResult]:
    """The frame loop: each ``(stem, rgb uint8 H×W×3, depth metres H×W or None)`` through ``policy``.

    Each frame is fitted to the model (:func:`fit_map`: ``roi``, then ``crop``; the camera is
    :func:`frame_intrinsics` of ``intrinsics`` and ``fx, fy, cx, cy``), its hand segmented (``segmenter``,
    default :class:`~qfaap.policy.person.PersonSegmenter`; a segmenter of :mod:`qfaap.sim.segment` gets the
    fitted camera too, any other callable ``(rgb, depth) -> H×W bool``), and every method of ``methods`` run.
    Depth holes are NaN (unknown); a grasp centre without valid depth gets no robot pose. With a 4×4
    ``T_base_cam`` grasps are in the robot base frame; ``T_base_cam="table"`` fits each frame's table
    plane (:func:`table_pose`) and poses the grasps on it. Yields one :class:`FrameResult` per frame,
    lazily (a video is never held in memory).
    """
    import numpy as np

    from .grasp_policy import check_methods

    methods = check_methods(methods)
    policy.check(methods)
    if segmenter is None:
        segmenter = make_frame_segmenter("person")
    size = int(policy.model.input_size)
    on_table = isinstance(T_base_cam, str)
    if on_table and T_base_cam != "table":
        raise ConfigError(f"T_base_cam must be a 4x4 transform or 'table', got {T_base_cam!r}")
    for stem, rgb, depth in frames:
        h, w = rgb.shape[:2]
        check_depth_size(depth, w, h, "the depth", stem)
        check_frame_size(intrinsics, w, h, "the intrinsics", stem)
        fmap = fit_map(w, h, size, crop, roi)
        intr = fmap.intrinsics(frame_intrinsics(w, h, intrinsics, fx=fx, fy=fy, cx=cx, cy=cy))
        rgb, depth = fmap.fit(rgb), None if depth is None else fmap.fit(depth, nearest=True)
        mask = np.asarray(segmenter(rgb, depth, intrinsics=intr) if isinstance(segmenter, HandSegmenter)
                          else segmenter(rgb, depth), dtype=bool)
        T = table_pose(depth, intr, mask, stem) if on_table else T_base_cam
        t = time.perf_counter()
        outs = policy.run(rgb, depth, mask, intrinsics=intr, T_base_cam=T, methods=methods)
        yield FrameResult(stem, rgb, depth, mask, intr, outs, time.perf_counter() - t,
                          grasp_frame="table" if on_table else "camera" if T is None else "robot", T_base_cam=T,
                          frame_map=fmap)


# ----------------------------------------------------------------------------- the command's run


@dataclass
class RunFramesResult:
    """What :func:`run_frames` did."""

    frames: int                    # frames run
    out: Path                      # the output folder
    video: Path | None             # the annotated video (a video input), else None (one PNG per frame in out)
    grasps: Path                   # grasps.jsonl
    policy_seconds: float          # the policy's time over all frames
    methods: list[str]
    config: RunFramesConfig = field(repr=False)   # the settings that ran (precision resolved)
    device: str = ""

    def summary(self) -> str:
        """The command's last line: frames, where they went, the policy's time per frame."""
        from ..runtime.precision import describe

        where = self.video if self.video is not None else self.out
        return (f"{self.frames} frame(s) -> {where}; grasps in {self.grasps}; policy "
                f"{1000 * self.policy_seconds / max(self.frames, 1):.0f} ms per frame ({', '.join(self.methods)}, "
                f"PQGD N={self.config.pqgd_iters}, {self.device}, {describe(self.config.precision)})")


def check_run_frames_config(cfg: RunFramesConfig) -> list[str]:
    """Check ``cfg`` before anything loads; returns its methods. Errors are one line naming the value."""
    from .grasp_policy import METHOD_SPECS, check_methods

    methods = check_methods(cfg.methods)
    check_precision(cfg.precision)
    if not cfg.checkpoint:
        raise ConfigError("run-frames needs --checkpoint MODEL.pt (or a shipped model's name, e.g. grconvnet-real)")
    if not cfg.input:
        raise ConfigError("run-frames needs --input VIDEO|DIR")
    if not cfg.out:
        raise ConfigError("run-frames needs --out DIR")
    if cfg.crop not in CROPS:
        raise ConfigError(f"unknown --crop {cfg.crop!r}; use center or resize")
    if cfg.every < 1 or cfg.max_frames < 0:
        raise ConfigError("--every must be >= 1 and --max-frames >= 0")
    if Path(cfg.input).is_dir() and Path(cfg.out).resolve() == Path(cfg.input).resolve():
        raise ConfigError(f"--out {cfg.out} is the input folder; the annotated images would overwrite the frames")
    if cfg.depth and not Path(cfg.depth).is_dir():
        raise ConfigError(f"depth folder not found: {cfg.depth}")
    needs_depth = [m for m in methods if METHOD_SPECS[m].needs_depth]
    if needs_depth and not cfg.depth:
        raise ConfigError(f"method(s) {', '.join(needs_depth)} read what touches the hand from the depth image: "
                          "pass --depth DEPTH_DIR")
    if cfg.clearance_mm > 0 and not cfg.depth and cfg.clearance_depth_m is None:
        raise ConfigError("--clearance-mm needs --depth DEPTH_DIR or --clearance-depth-m (the depth to assume)")
    if cfg.min_object_height_mm > 0 and not cfg.depth:
        raise ConfigError("--min-object-height-mm fits the table plane to the depth image: pass --depth DEPTH_DIR")
    if cfg.camera_pose == "table" and not cfg.depth:
        raise ConfigError("--camera-pose table fits the table plane to the depth image: pass --depth DEPTH_DIR")
    if cfg.depth_scale is not None and not (0 < cfg.depth_scale < math.inf):
        raise ConfigError(f"--depth-scale must be > 0 (metres per depth unit), got {cfg.depth_scale}")
    for name in ("fx", "fy"):
        value = getattr(cfg, name)
        if value is not None and not (0 < value < math.inf):
            raise ConfigError(f"--{name} must be a focal length > 0 (px), got {value}")
    if cfg.roi is not None and (len(cfg.roi) != 4 or min(cfg.roi[2:]) < 1 or min(cfg.roi[:2]) < 0):
        raise ConfigError(f"--roi takes X Y W H (top-left corner >= 0, size > 0, in px), got "
                          f"{' '.join(map(str, cfg.roi))}")
    return methods


class _FrameWriter:
    """The annotated frames: one PNG per frame, or an mp4 that appears complete or not at all."""

    def __init__(self, out: Path, video_name: str | None, fps: float):
        self.out, self.fps = out, fps
        self.video = out / video_name if video_name else None
        self.tmp = out / f".{video_name}.tmp.mp4" if video_name else None
        self.writer = None

    def write(self, stem: str, img) -> None:
        import cv2

        from ..fileio import atomic_imwrite

        if self.video is None:
            atomic_imwrite(self.out / f"{stem}.png", img, rgb=True)
            return
        if self.writer is None:
            self.writer = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps,
                                          (img.shape[1], img.shape[0]))
            if not self.writer.isOpened():
                raise ConfigError(f"OpenCV cannot write an mp4 video into {self.out}")
        self.writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))

    def close(self, finished: bool) -> Path | None:
        """Release the video; keep it when ``finished``, else delete it. Returns the video, if kept."""
        if self.writer is None:
            return None
        self.writer.release()
        if self.tmp is not None and self.tmp.exists():
            if finished:
                os.replace(self.tmp, self.video)
                return self.video
            self.tmp.unlink()
        return None


def run_frames(cfg: RunFramesConfig, *, log: Log | None = None) -> RunFramesResult:
    """Run ``cfg``: read its input, run :func:`policy_frames`, write the output folder; ``log`` gets a line per frame.

    ``cfg`` is not modified; :attr:`RunFramesResult.config` holds the settings that ran.
    """
    import dataclasses

    from ..records import RecordLog
    from ..runs import save_resolved_config
    from ..shipped.registry import resolve_model_files
    from .grasp_policy import METHOD_SPECS, load_policy

    say = log or (lambda s: None)
    cfg = dataclasses.replace(cfg, methods=list(cfg.methods))
    needs_patch = any(METHOD_SPECS[m].patch == "aqp" for m in cfg.methods if m in METHOD_SPECS)
    cfg.checkpoint, cfg.patch = resolve_model_files(cfg.checkpoint, cfg.patch, needs_patch=needs_patch, log=say)
    methods = check_run_frames_config(cfg)
    policy_cfg = policy_config_of(cfg)
    segmenter = make_frame_segmenter(cfg.segmenter, cfg.onnx_model)
    T_base_cam = "table" if cfg.camera_pose == "table" else read_pose(cfg.camera_pose)
    camera = read_intrinsics(cfg.intrinsics) if cfg.intrinsics else None
    raw, in_fps, is_video = read_frames(cfg.input, cfg.every, cfg.max_frames)
    policy = load_policy(cfg.checkpoint, cfg.patch, policy_cfg, cfg.device)
    policy.check(methods)
    cfg.precision = policy.precision   # config.yaml records what ran, not "auto"

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    save_resolved_config(out, cfg)
    log_path = out / "grasps.jsonl"
    if log_path.exists():
        log_path.unlink()   # a fresh run replaces the previous run's log
    store = RecordLog(log_path)
    fps = cfg.fps or (in_fps / cfg.every if in_fps else 10.0)
    writer = _FrameWriter(out, f"{Path(cfg.input).stem}_qfaap.mp4" if is_video else None, fps)
    n, policy_s, finished = 0, 0.0, False
    try:
        for r in policy_frames(policy, _with_depth(cfg, raw, methods, camera), methods=methods,
                               segmenter=segmenter, crop=cfg.crop, fx=cfg.fx, fy=cfg.fy, cx=cfg.cx, cy=cfg.cy,
                               intrinsics=camera, roi=cfg.roi, T_base_cam=T_base_cam):
            policy_s += r.seconds
            store.append(r.record())
            writer.write(r.stem, r.figure())
            n += 1
            say(r.line())
        finished = True
    finally:
        video = writer.close(finished)
    return RunFramesResult(frames=n, out=out, video=video if is_video else None, grasps=log_path,
                           policy_seconds=policy_s, methods=methods, config=cfg, device=str(policy.device))


def _with_depth(cfg: RunFramesConfig, raw: Iterable[tuple[str, Any]], methods: Sequence[str], camera):
    """``(stem, rgb, depth or None)`` of each frame of ``raw``, its depth read from ``cfg.depth``; a depth file of
    another size than its frame, intrinsics of another size, or a frame without the valid depth that
    ``methods`` and ``cfg`` need is a one-line error naming the file."""
    import numpy as np

    from .grasp_policy import METHOD_SPECS

    folder = DepthFolder(cfg.depth, cfg.input if Path(cfg.input).is_dir() else None) if cfg.depth else None
    needs_depth = [m for m in methods if METHOD_SPECS[m].needs_depth]   # what needs a depth image on every frame
    if cfg.min_object_height_mm > 0:
        needs_depth.append("--min-object-height-mm")
    if cfg.clearance_mm > 0 and cfg.clearance_depth_m is None:
        needs_depth.append("--clearance-mm")
    if cfg.camera_pose == "table":
        needs_depth.append("--camera-pose table")
    for stem, rgb in raw:
        h, w = rgb.shape[:2]
        check_frame_size(camera, w, h, f"intrinsics {cfg.intrinsics}", stem)
        path = None if folder is None else folder.find(stem)
        depth = None if path is None else load_depth(path, cfg.depth_scale)
        if depth is not None:
            check_depth_size(depth, w, h, f"depth {path}", stem)
            if not np.isfinite(depth).any():   # all zero or NaN: no depth at all, never a guessed one
                if needs_depth:
                    raise ConfigError(f"depth {path} holds no valid depth (every pixel 0 or NaN), which "
                                      f"{', '.join(needs_depth)} needs")
                depth = None
        elif needs_depth:
            hint = (f" (beside the colour frames only {', '.join(folder.suffixes)} files are depth: give image "
                    "depth its own folder)") if folder is not None and folder.beside else ""
            raise ConfigError(f"frame {stem} has no depth image in {cfg.depth}{hint}, which "
                              f"{', '.join(needs_depth)} needs")
        yield stem, rgb, depth
