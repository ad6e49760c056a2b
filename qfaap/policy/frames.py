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

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Literal, Mapping, Sequence

from ..config import checkpoint_field, device_field, patch_field
from ..errors import ConfigError, DatasetError
from ..runtime.precision import check_precision
from .config import PolicyConfig, policy_field, policy_settings

Log = Callable[[str], None]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
DEPTH_SUFFIXES = (".npy", ".tiff", ".tif", ".png", ".exr")
SEGMENTERS = ("skin", "onnx")   # run-frames: real frames have no segmentation buffer (qfaap.sim.segment)
CROPS = ("center", "resize")


@dataclass
class RunFramesConfig:
    """``qfaap run-frames`` settings; every field is a YAML key and a ``--flag``."""

    checkpoint: str = checkpoint_field()
    patch: str | None = patch_field(None, "AQP image (.png) or tensor (.pt); needed by qfaap*")
    input: str = field(default="", metadata={"help": "a video file or a folder of images"})
    depth: str | None = field(default=None, metadata={
        "help": "folder of depth images aligned to colour, one per frame with the same stem "
                "(video frames: 000000, 000001, ...): .npy / float .tif in m, 16-bit .png in mm"})
    depth_scale: float | None = field(default=None, metadata={
        "help": "metres per depth unit (default: 0.001 for integer images, 1 for float)"})
    out: str = field(default="", metadata={"help": "output folder"})
    methods: list[str] = field(default_factory=lambda: ["original", "qfaap"], metadata={
        "help": "methods: original, original-sz, qfaap, qfaap-nsz, noise-sz, adjacent-sz, qfaap-adjacent-sz, "
                "recommended, qfaap-recommended (the last four need --depth)"})
    segmenter: str = field(default="skin", metadata={"help": "hand segmenter: skin or onnx"})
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
    scene_share: float = policy_field("scene_share")
    search_limit: int = policy_field("search_limit")
    crop: str = field(default="center", metadata={
        "help": "center: centre crop to the model size (as the reference robot loop); resize: whole frame"})
    fx: float = field(default=612.0, metadata={"help": "focal length x of the recorded frames (px; D435 colour)"})
    fy: float | None = field(default=None, metadata={"help": "focal length y (default fx)"})
    cx: float | None = field(default=None, metadata={"help": "principal point x (default the frame centre)"})
    cy: float | None = field(default=None, metadata={"help": "principal point y (default the frame centre)"})
    camera_pose: str | None = field(default=None, metadata={
        "help": "4x4 robot-base-from-camera transform (.npy, or text with 16 numbers) for robot-frame grasps"})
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


def read_depth(folder: str | os.PathLike | None, stem: str, scale: float | None = None):
    """The frame's depth in metres (holes inpainted), or None when ``folder`` has no file for ``stem``.

    ``.npy`` and float images are metres, integer images millimetres, unless ``scale`` (metres per unit) says.
    """
    import numpy as np

    from ..data.io import depth_holes, inpaint_depth

    if folder is None:
        return None
    folder = Path(folder)
    for suffix in DEPTH_SUFFIXES:
        p = folder / f"{stem}{suffix}"
        if p.is_file():
            break
    else:
        return None
    if p.suffix == ".npy":
        try:
            raw = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise DatasetError(f"cannot read depth {p}: {exc}") from None
    else:
        import cv2

        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)   # raw dtype: integer images are millimetres
        if raw is None:
            raise DatasetError(f"cannot read depth image {p}")
        if raw.ndim == 3:
            raw = raw[..., 0]
    if raw.ndim != 2:
        raise DatasetError(f"depth {p} must be one channel H×W, got shape {raw.shape}")
    s = scale if scale is not None else (0.001 if np.issubdtype(raw.dtype, np.integer) else 1.0)
    depth = raw.astype(np.float32) * np.float32(s)
    if depth_holes(depth).all():
        return None
    return inpaint_depth(depth)


def read_pose(path: str | os.PathLike | None):
    """A 4×4 robot-base-from-camera transform from ``.npy`` or a text file of 16 numbers (None stays None)."""
    import numpy as np

    if path is None:
        return None
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"camera pose file not found: {p}")
    try:
        T = np.load(p, allow_pickle=False) if p.suffix == ".npy" else np.array(
            p.read_text().replace(",", " ").replace("[", " ").replace("]", " ").split(), dtype=np.float64)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read camera pose {p}: {exc}") from None
    T = np.asarray(T, dtype=np.float64).reshape(-1)
    if T.size != 16:
        raise ConfigError(f"camera pose {p} must hold a 4x4 matrix (16 numbers), got {T.size}")
    return T.reshape(4, 4)


# ----------------------------------------------------------------------------- the frame loop


def fit_frame(rgb, depth, size: int, mode: str = "center", *, fx: float = 612.0, fy: float | None = None,
              cx: float | None = None, cy: float | None = None):
    """Crop or resize a frame (and its depth) to ``size``×``size``; returns ``(rgb, depth, intrinsics)``.

    ``center`` takes the centre square (a frame smaller than ``size`` is scaled
    up first), ``resize`` the whole frame. The intrinsics of the full frame
    (``fy`` default ``fx``, principal point default the frame centre) follow
    the crop and the scaling, so grasps come out in the recording camera's frame.
    """
    import cv2

    from ..sim.camera import Intrinsics

    if mode not in CROPS:
        raise ConfigError(f"unknown --crop {mode!r}; use center or resize")
    h, w = rgb.shape[:2]
    fy = fy if fy is not None else fx
    cx = cx if cx is not None else (w - 1) / 2.0
    cy = cy if cy is not None else (h - 1) / 2.0
    if depth is not None and depth.shape != (h, w):
        depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
    if mode == "resize":
        sx, sy = size / w, size / h
        rgb = cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA if sx < 1 else cv2.INTER_LINEAR)
        if depth is not None:
            depth = cv2.resize(depth, (size, size), interpolation=cv2.INTER_NEAREST)
        return rgb, depth, Intrinsics(size, size, fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5)
    s = max(1.0, size / min(h, w))   # frames smaller than the model input are scaled up first
    if s > 1.0:
        w2, h2 = int(round(w * s)), int(round(h * s))
        rgb = cv2.resize(rgb, (w2, h2), interpolation=cv2.INTER_LINEAR)
        if depth is not None:
            depth = cv2.resize(depth, (w2, h2), interpolation=cv2.INTER_NEAREST)
        fx, fy, cx, cy = fx * s, fy * s, (cx + 0.5) * s - 0.5, (cy + 0.5) * s - 0.5
        h, w = h2, w2
    top, left = (h - size) // 2, (w - size) // 2
    rgb = rgb[top:top + size, left:left + size]
    if depth is not None:
        depth = depth[top:top + size, left:left + size]
    return rgb, depth, Intrinsics(size, size, fx, fy, cx - left, cy - top)


@dataclass
class FrameResult:
    """One frame through the policy: the frame as the model saw it, the hand mask and each method's output."""

    stem: str
    rgb: Any                 # size×size×3 uint8 (cropped or resized)
    depth: Any               # size×size metres, or None
    mask: Any                # size×size bool: the segmented hand
    intrinsics: Any          # qfaap.sim.camera.Intrinsics of the fitted frame
    outputs: Mapping[str, Any]   # method -> qfaap.policy.PolicyOutput
    seconds: float           # the policy's time on this frame (all methods)
    in_robot_frame: bool = False   # grasps are in the robot base frame (a camera pose was given)

    def record(self) -> dict[str, Any]:
        """The frame's ``grasps.jsonl`` line."""
        from .grasp_policy import outputs_summary

        return {"key": self.stem, "frame": self.stem, "hand_pixels": int(self.mask.sum()),
                "has_depth": self.depth is not None,
                "frame_of_grasp": "robot" if self.in_robot_frame else "camera",
                "methods": outputs_summary(self.outputs)}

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
                  segmenter=None, crop: str = "center", fx: float = 612.0, fy: float | None = None,
                  cx: float | None = None, cy: float | None = None, T_base_cam=None) -> Iterator[FrameResult]:
    """The frame loop: each ``(stem, rgb uint8 H×W×3, depth metres H×W or None)`` through ``policy``.

    Each frame is fitted to the model (:func:`fit_frame` with ``crop`` and the
    camera ``fx, fy, cx, cy``), its hand segmented (``segmenter``, default skin
    colour; a callable ``(rgb, depth) -> H×W bool``), and every method of
    ``methods`` run; with ``T_base_cam`` grasps are in the robot base frame.
    Yields one :class:`FrameResult` per frame, lazily (a video is never held in memory).
    """
    import numpy as np

    from .grasp_policy import check_methods

    methods = check_methods(methods)
    policy.check(methods)
    if segmenter is None:
        from ..sim.segment import make_segmenter

        segmenter = make_segmenter("skin", kinds=SEGMENTERS)
    size = int(policy.model.input_size)
    for stem, rgb, depth in frames:
        rgb, depth, intr = fit_frame(rgb, depth, size, crop, fx=fx, fy=fy, cx=cx, cy=cy)
        mask = np.asarray(segmenter(rgb, depth), dtype=bool)
        t = time.perf_counter()
        outs = policy.run(rgb, depth, mask, intrinsics=intr, T_base_cam=T_base_cam, methods=methods)
        yield FrameResult(stem, rgb, depth, mask, intr, outs, time.perf_counter() - t,
                          in_robot_frame=T_base_cam is not None)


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
        raise ConfigError("run-frames needs --checkpoint MODEL.pt")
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
    needs_depth = [m for m in methods if METHOD_SPECS[m].zero_adjacent]
    if needs_depth and not cfg.depth:
        raise ConfigError(f"method(s) {', '.join(needs_depth)} grow what touches the hand over the depth image: "
                          "pass --depth DEPTH_DIR")
    if cfg.clearance_mm > 0 and not cfg.depth and cfg.clearance_depth_m is None:
        raise ConfigError("--clearance-mm needs --depth DEPTH_DIR or --clearance-depth-m (the depth to assume)")
    if cfg.min_object_height_mm > 0 and not cfg.depth:
        raise ConfigError("--min-object-height-mm fits the table plane to the depth image: pass --depth DEPTH_DIR")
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
    from ..sim.segment import make_segmenter
    from .grasp_policy import METHOD_SPECS, load_policy

    say = log or (lambda s: None)
    cfg = dataclasses.replace(cfg, methods=list(cfg.methods))
    needs_patch = any(METHOD_SPECS[m].patch == "aqp" for m in cfg.methods if m in METHOD_SPECS)
    cfg.checkpoint, cfg.patch = resolve_model_files(cfg.checkpoint, cfg.patch, needs_patch=needs_patch, log=say)
    methods = check_run_frames_config(cfg)
    policy_cfg = policy_config_of(cfg)
    segmenter = make_segmenter(cfg.segmenter, cfg.onnx_model, kinds=SEGMENTERS)
    T_base_cam = read_pose(cfg.camera_pose)
    raw, in_fps, is_video = read_frames(cfg.input, cfg.every, cfg.max_frames)
    policy = load_policy(cfg.checkpoint, cfg.patch, policy_cfg, cfg.device)
    policy.check(methods)
    cfg.precision = policy.precision   # config.yaml records what ran, not "auto"

    depth_dir = Path(cfg.depth) if cfg.depth else None
    # what needs a depth image on every frame
    needs_depth = [m for m in methods if METHOD_SPECS[m].zero_adjacent]
    if cfg.min_object_height_mm > 0:
        needs_depth.append("--min-object-height-mm")
    if cfg.clearance_mm > 0 and cfg.clearance_depth_m is None:
        needs_depth.append("--clearance-mm")

    def with_depth():
        for stem, rgb in raw:
            depth = read_depth(depth_dir, stem, cfg.depth_scale)
            if depth is None and needs_depth:
                raise ConfigError(f"frame {stem} has no depth image in {depth_dir}, which "
                                  f"{', '.join(needs_depth)} needs")
            yield stem, rgb, depth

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
        for r in policy_frames(policy, with_depth(), methods=methods, segmenter=segmenter, crop=cfg.crop,
                               fx=cfg.fx, fy=cfg.fy, cx=cfg.cx, cy=cfg.cy, T_base_cam=T_base_cam):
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

