"""``qfaap run-frames``: the QFAAP policy on recorded frames (a video file or an image folder).

For a user with a camera and no robot: each frame is centre-cropped (or
resized) to the model's input size, the hand is segmented (skin colour or an
ONNX model), every method runs, and the frame is written with each method's
quality map and chosen grasp (a video for a video input, one image per frame
for a folder), plus ``grasps.jsonl`` with each method's grasp in pixels and,
given depth, in the camera (or, with ``--camera-pose``, the robot) frame, and
``config.yaml`` (the resolved settings, with the ``--precision`` that ran).
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from ..precision import PRECISION_HELP, check_precision

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
DEPTH_SUFFIXES = (".npy", ".tiff", ".tif", ".png", ".exr")


@dataclass
class RunFramesConfig:
    """``qfaap run-frames`` settings."""

    checkpoint: str = field(default="", metadata={"help": "grasp model checkpoint (.pt)"})
    patch: str | None = field(default=None, metadata={"help": "AQP image (.png) or tensor (.pt); needed by qfaap*"})
    input: str = field(default="", metadata={"help": "a video file or a folder of images"})
    depth: str | None = field(default=None, metadata={
        "help": "folder of depth images aligned to colour, one per frame with the same stem "
                "(video frames: 000000, 000001, ...): .npy / float .tif in m, 16-bit .png in mm"})
    depth_scale: float | None = field(default=None, metadata={
        "help": "metres per depth unit (default: 0.001 for integer images, 1 for float)"})
    out: str = field(default="", metadata={"help": "output folder"})
    methods: list[str] = field(default_factory=lambda: ["original", "qfaap"], metadata={
        "help": "methods: original, original-sz, qfaap, qfaap-nsz, noise-sz, adjacent-sz (needs --depth), "
                "qfaap-adjacent-sz (needs --depth)"})
    segmenter: str = field(default="skin", metadata={"help": "hand segmenter: skin or onnx"})
    onnx_model: str | None = field(default=None, metadata={"help": "ONNX hand-segmentation model (--segmenter onnx)"})
    pqgd_iters: int = field(default=5, metadata={"help": "PQGD iterations in the hand"})
    safety_margin_px: int = field(default=0, metadata={"help": "also zero quality this many px around the hand"})
    min_quality: float = field(default=0.2, metadata={"help": "no grasp below this smoothed quality"})
    clearance_mm: float = field(default=0.0, metadata={
        "help": "reject grasps whose xArm finger pads come within this many mm of the hand (0: off)"})
    candidates: int = field(default=20, metadata={"help": "with --clearance-mm: quality peaks tried, best first"})
    clearance_depth_m: float | None = field(default=None, metadata={
        "help": "with --clearance-mm and no --depth: the camera-to-scene depth (m) that scales the finger pads"})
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
    device: str = field(default="auto", metadata={"help": "torch device"})
    precision: str = field(default="auto", metadata={"help": PRECISION_HELP})


def register(subparsers, name: str, help_text: str) -> None:
    from ..config import add_config_args

    p = subparsers.add_parser(
        name, help=help_text,
        description="Run the QFAAP policy on a video or an image folder and write annotated frames. "
                    "Example: qfaap run-frames --checkpoint model.pt --patch aqp.png --input clip.mp4 "
                    "--out runs/clip  (add --depth DEPTH_DIR for grasp positions in metres).")
    add_config_args(p, RunFramesConfig)
    p.set_defaults(func=run)


# ----------------------------------------------------------------------------- inputs


def _frames(path: Path, every: int, max_frames: int) -> tuple[Iterator[tuple[str, "object"]], float | None, bool]:
    """(iterator of (stem, RGB uint8 frame), input fps or None, is_video)."""
    import cv2

    from ..errors import ConfigError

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


def _read_depth(folder: Path | None, stem: str, scale: float | None):
    """The frame's depth in metres (holes inpainted), or None when the folder has no file for it."""
    import numpy as np

    from ..data.io import depth_holes, inpaint_depth
    from ..errors import DatasetError

    if folder is None:
        return None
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


def _read_pose(path: str | None):
    import numpy as np

    from ..errors import ConfigError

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


def _fit(rgb, depth, size: int, mode: str, cfg: RunFramesConfig):
    """Crop or resize a frame (and its depth) to size×size; returns (rgb, depth, intrinsics)."""
    import cv2

    from ..sim.camera import Intrinsics

    h, w = rgb.shape[:2]
    fx, fy = cfg.fx, cfg.fy if cfg.fy is not None else cfg.fx
    cx = cfg.cx if cfg.cx is not None else (w - 1) / 2.0
    cy = cfg.cy if cfg.cy is not None else (h - 1) / 2.0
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


# ----------------------------------------------------------------------------- run


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from ..config import config_from_args
    from ..errors import ConfigError
    from ..fileio import atomic_imwrite
    from ..policy import METHOD_SPECS, PolicyConfig, check_methods, load_policy, outputs_summary
    from ..precision import describe
    from ..runs import save_resolved_config
    from ..trials.figures import methods_figure
    from ..trials.store import TrialStore

    cfg = config_from_args(RunFramesConfig, args)
    methods = check_methods(cfg.methods)
    check_precision(cfg.precision)
    if not cfg.checkpoint:
        raise ConfigError("run-frames needs --checkpoint MODEL.pt")
    if not cfg.input:
        raise ConfigError("run-frames needs --input VIDEO|DIR")
    if not cfg.out:
        raise ConfigError("run-frames needs --out DIR")
    if cfg.crop not in ("center", "resize"):
        raise ConfigError(f"unknown --crop {cfg.crop!r}; use center or resize")
    if cfg.every < 1 or cfg.max_frames < 0:
        raise ConfigError("--every must be >= 1 and --max-frames >= 0")
    if Path(cfg.input).is_dir() and Path(cfg.out).resolve() == Path(cfg.input).resolve():
        raise ConfigError(f"--out {cfg.out} is the input folder; the annotated images would overwrite the frames")
    depth_dir = Path(cfg.depth) if cfg.depth else None
    if depth_dir is not None and not depth_dir.is_dir():
        raise ConfigError(f"depth folder not found: {depth_dir}")
    needs_depth = [m for m in methods if METHOD_SPECS[m].zero_adjacent]
    if needs_depth and depth_dir is None:
        raise ConfigError(f"method(s) {', '.join(needs_depth)} grow what touches the hand over the depth image: "
                          "pass --depth DEPTH_DIR")
    if cfg.clearance_mm > 0 and depth_dir is None and cfg.clearance_depth_m is None:
        raise ConfigError("--clearance-mm needs --depth DEPTH_DIR or --clearance-depth-m (the depth to assume)")
    if cfg.segmenter == "skin":
        from ..sim.segment import SkinSegmenter

        segmenter = SkinSegmenter()
    elif cfg.segmenter == "onnx":
        if not cfg.onnx_model:
            raise ConfigError("--segmenter onnx needs --onnx-model MODEL.onnx")
        if not Path(cfg.onnx_model).is_file():
            raise ConfigError(f"ONNX hand-segmentation model not found: {cfg.onnx_model}")
        from ..sim.segment import OnnxSegmenter

        segmenter = OnnxSegmenter(cfg.onnx_model)
    else:
        raise ConfigError(f"unknown hand segmenter {cfg.segmenter!r}; use skin or onnx")
    T_base_cam = _read_pose(cfg.camera_pose)
    frames, in_fps, is_video = _frames(Path(cfg.input), cfg.every, cfg.max_frames)
    policy_cfg = PolicyConfig(pqgd_iters=cfg.pqgd_iters, safety_margin_px=cfg.safety_margin_px,
                              min_quality=cfg.min_quality, clearance_mm=cfg.clearance_mm, candidates=cfg.candidates,
                              clearance_depth_m=cfg.clearance_depth_m, precision=cfg.precision)
    policy = load_policy(cfg.checkpoint, cfg.patch, policy_cfg, cfg.device)
    policy.check(methods)
    size = int(policy.model.input_size)
    cfg.precision = policy.precision   # config.yaml records what ran, not "auto"

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    save_resolved_config(out, cfg)
    log_path = out / "grasps.jsonl"
    if log_path.exists():
        log_path.unlink()   # a fresh run replaces the previous run's log
    store = TrialStore(log_path)
    writer = video_tmp = video_path = None
    n, policy_s, finished = 0, 0.0, False
    try:
        for stem, rgb in frames:
            depth = _read_depth(depth_dir, stem, cfg.depth_scale)
            if depth is None and (needs_depth or (cfg.clearance_mm > 0 and cfg.clearance_depth_m is None)):
                raise ConfigError(f"frame {stem} has no depth image in {depth_dir}, which "
                                  f"{', '.join(needs_depth) or '--clearance-mm'} needs")
            rgb, depth, intr = _fit(rgb, depth, size, cfg.crop, cfg)
            mask = np.asarray(segmenter(rgb, depth), dtype=bool)
            t = time.perf_counter()
            outs = policy.run(rgb, depth, mask, intrinsics=intr, T_base_cam=T_base_cam, methods=methods)
            policy_s += time.perf_counter() - t
            store.append({"key": stem, "frame": stem, "hand_pixels": int(mask.sum()),
                          "has_depth": depth is not None, "frame_of_grasp": "robot" if T_base_cam is not None
                          else "camera", "methods": outputs_summary(outs)})
            img = methods_figure(rgb, mask, outs, title_rows=[f"frame {stem}"])
            if is_video:
                import cv2

                if writer is None:
                    video_path = out / f"{Path(cfg.input).stem}_qfaap.mp4"
                    video_tmp = out / f".{video_path.name}.tmp.mp4"
                    fps = cfg.fps or (in_fps / cfg.every if in_fps else 10.0)
                    writer = cv2.VideoWriter(str(video_tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                             (img.shape[1], img.shape[0]))
                    if not writer.isOpened():
                        raise ConfigError(f"OpenCV cannot write an mp4 video into {out}")
                writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            else:
                atomic_imwrite(out / f"{stem}.png", img, rgb=True)
            n += 1
            labels = ", ".join(
                f"{m}: " + (f"none ({o.no_grasp_reason})" if o.grasp is None
                            else f"({o.grasp[0]:.0f},{o.grasp[1]:.0f}) q={o.grasp[5]:.2f}")
                for m, o in outs.items())
            print(f"frame {stem}: hand {int(mask.sum())} px; {labels}", flush=True)
        finished = True
    finally:
        if writer is not None:
            writer.release()
            if video_tmp is not None and video_tmp.exists():
                if finished:   # the video appears complete or not at all
                    os.replace(video_tmp, video_path)
                else:
                    video_tmp.unlink()
    where = video_path if is_video else out
    print(f"{n} frame(s) -> {where}; grasps in {log_path}; policy {1000 * policy_s / max(n, 1):.0f} ms per frame "
          f"({', '.join(methods)}, PQGD N={cfg.pqgd_iters}, {policy.device}, {describe(cfg.precision)})")
    return 0
