"""Hand segmenters: where is the human hand (and forearm) in a frame.

Three implementations of one interface, chosen by name with
:func:`create_segmenter`:

* ``sim``  - the simulator's ground truth from the segmentation buffer;
* ``skin`` - OpenCV skin-colour segmentation (YCrCb and HSV ranges, then
  morphology and a minimum blob size), for real frames without a model;
* ``onnx`` - a user's segmentation model run by onnxruntime (optional extra
  ``qfaap[onnx]``; imported only when used).

A command's ``--segmenter KIND [--onnx-model M.onnx]`` is checked by
:func:`check_segmenter` (a one-line error) and built by :func:`make_segmenter`;
``qfaap sim-trials`` and ``qfaap run-frames`` both go through them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import ConfigError
from ._bullet import SimError

#: the hand segmenters a command may name (``sim``: the simulator's ground truth)
SEGMENTER_KINDS = ("sim", "skin", "onnx")


class HandSegmenter(ABC):
    """``segment(rgb, depth=None, seg=None, intrinsics=None) -> bool mask (H, W)`` of hand and forearm pixels
    (``intrinsics``: the frame's camera, for segmenters that read the scene's geometry)."""

    name = "base"

    @abstractmethod
    def segment(self, rgb: np.ndarray, depth: np.ndarray | None = None, seg: np.ndarray | None = None,
                intrinsics=None) -> np.ndarray:
        ...

    def __call__(self, rgb, depth=None, seg=None, intrinsics=None) -> np.ndarray:
        return self.segment(rgb, depth, seg, intrinsics)


class SimSegmenter(HandSegmenter):
    """Ground truth: pixels whose body id (segmentation buffer) is one of ``hand_bodies``."""

    name = "sim"

    def __init__(self, hand_bodies: int | Sequence[int]):
        self.hand_bodies = [int(hand_bodies)] if np.isscalar(hand_bodies) else [int(b) for b in hand_bodies]

    def segment(self, rgb, depth=None, seg=None, intrinsics=None) -> np.ndarray:
        if seg is None:
            raise SimError("the sim hand segmenter needs the segmentation buffer (seg=frame.seg)")
        return np.isin(np.asarray(seg), self.hand_bodies)


class SkinSegmenter(HandSegmenter):
    """Skin-colour thresholds in YCrCb and HSV, opened and closed, blobs below ``min_area`` dropped."""

    name = "skin"

    def __init__(self, cr=(135, 180), cb=(80, 135), min_value: int = 35, kernel: int = 5,
                 min_area: float = 0.002):
        self.cr, self.cb, self.min_value = cr, cb, min_value
        self.kernel, self.min_area = kernel, min_area

    def colour_mask(self, rgb) -> np.ndarray:
        """H×W bool: the pixels within the colour ranges, before the morphology and the blob filter."""
        import cv2

        rgb = np.ascontiguousarray(np.asarray(rgb, dtype=np.uint8)[..., :3])
        ycc = cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb)
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        cr, cb = ycc[..., 1], ycc[..., 2]
        h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
        return ((cr >= self.cr[0]) & (cr <= self.cr[1]) & (cb >= self.cb[0]) & (cb <= self.cb[1])
                & (v >= self.min_value) & ((h <= 25) | (h >= 165)) & (s >= 25) & (s <= 200))

    def segment(self, rgb, depth=None, seg=None, intrinsics=None) -> np.ndarray:
        import cv2

        m = self.colour_mask(rgb)
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (self.kernel, self.kernel))
        m = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, k)
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, k, iterations=2)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        keep = np.zeros(n, dtype=bool)
        keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= self.min_area * m.size
        return keep[labels]


class OnnxSegmenter(HandSegmenter):
    """A user's ONNX model: input 1x3xHxW RGB in [0, 1] (optionally normalised), output logits or probabilities.

    The output may be 1x1xHxW (probability or logit of "hand") or 1xCxHxW with
    the hand as channel ``hand_channel``; it is resized to the frame.
    """

    name = "onnx"

    def __init__(self, model_path: str | Path, *, threshold: float = 0.5, hand_channel: int = 1,
                 mean: Sequence[float] = (0.0, 0.0, 0.0), std: Sequence[float] = (1.0, 1.0, 1.0),
                 input_size: tuple[int, int] | None = None):
        try:
            import onnxruntime as ort
        except ImportError:
            raise SimError("the onnx hand segmenter needs onnxruntime: pip install 'qfaap[onnx]'") from None
        path = Path(model_path)
        if not path.is_file():
            raise SimError(f"ONNX model not found: {path}")
        self.path = path
        try:   # onnxruntime raises its own exception types (InvalidProtobuf, Fail, ...) on a bad model
            self.session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
            inp = self.session.get_inputs()[0]
        except Exception as exc:
            raise SimError(f"cannot load the ONNX model {path}: {_first_line(exc)}") from None
        self.input_name = inp.name
        shape = inp.shape
        if input_size is None and len(shape) == 4 and all(isinstance(d, int) for d in shape[2:]):
            input_size = (int(shape[2]), int(shape[3]))
        self.input_size = input_size
        self.threshold, self.hand_channel = threshold, hand_channel
        self.mean = np.asarray(mean, dtype=np.float32).reshape(1, 3, 1, 1)
        self.std = np.asarray(std, dtype=np.float32).reshape(1, 3, 1, 1)

    def segment(self, rgb, depth=None, seg=None, intrinsics=None) -> np.ndarray:
        import cv2

        rgb = np.asarray(rgb)[..., :3]
        H, W = rgb.shape[:2]
        size = self.input_size or (H, W)
        try:   # the model is the user's: its input size, outputs and ops are known only by running it
            img = rgb if self.input_size is None else cv2.resize(rgb, (size[1], size[0]), interpolation=cv2.INTER_AREA)
            x = img.astype(np.float32).transpose(2, 0, 1)[None] / 255.0
            x = (x - self.mean) / self.std
            out = np.asarray(self.session.run(None, {self.input_name: x})[0], dtype=np.float32)
            return self._mask(out, H, W)
        except Exception as exc:
            raise SimError(f"the ONNX model {self.path} does not give a hand mask for a 1x3x{size[0]}x{size[1]} "
                           f"frame: {_first_line(exc)}") from None

    def _mask(self, out: np.ndarray, H: int, W: int) -> np.ndarray:
        """The model's output (1x1xHxW, 1xCxHxW or smaller) as the frame's boolean hand mask."""
        import cv2

        if out.ndim == 4:
            out = out[0, self.hand_channel] if out.shape[1] > 1 else out[0, 0]
        elif out.ndim == 3:
            out = out[0]
        if out.min() < 0.0 or out.max() > 1.0:   # logits
            out = 1.0 / (1.0 + np.exp(-out))
        if out.shape != (H, W):
            out = cv2.resize(out, (W, H), interpolation=cv2.INTER_LINEAR)
        return out > self.threshold


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return (text.splitlines()[0] if text else type(exc).__name__)[:200]


def create_segmenter(name: str, **kwargs) -> HandSegmenter:
    """``sim`` (needs ``hand_bodies``), ``skin`` or ``onnx`` (needs ``model_path``)."""
    table = {"sim": SimSegmenter, "skin": SkinSegmenter, "onnx": OnnxSegmenter}
    if name not in table:
        raise SimError(f"unknown hand segmenter {name!r}: use sim, skin or onnx")
    return table[name](**kwargs)


def _choices(kinds: Sequence[str]) -> str:
    kinds = list(kinds)
    return kinds[0] if len(kinds) == 1 else f"{', '.join(kinds[:-1])} or {kinds[-1]}"


def check_segmenter(kind: str, onnx_model: str | Path | None = None,
                    kinds: Sequence[str] = SEGMENTER_KINDS) -> str:
    """Check a command's segmenter ``kind`` (one of ``kinds``) and, for ``onnx``, its model file.

    Returns ``kind``; a bad value is a one-line :class:`~qfaap.errors.ConfigError` naming it.
    """
    if kind not in kinds:
        raise ConfigError(f"unknown hand segmenter {kind!r}; use {_choices(kinds)}")
    if kind == "onnx":
        if not onnx_model:
            raise ConfigError("--segmenter onnx needs --onnx-model MODEL.onnx")
        if not Path(onnx_model).is_file():
            raise ConfigError(f"ONNX hand-segmentation model not found: {onnx_model}")
    return kind


def make_segmenter(kind: str = "skin", onnx_model: str | Path | None = None,
                   kinds: Sequence[str] = SEGMENTER_KINDS) -> HandSegmenter | None:
    """The segmenter of a command's ``kind`` / ``onnx_model``, checked first (:func:`check_segmenter`).

    ``sim`` gives None: the ground truth needs the hand's body, which only the
    caller knows (it takes ``frame.seg == hand.body`` itself).
    """
    kind = check_segmenter(kind, onnx_model, kinds)
    if kind == "sim":
        return None
    return create_segmenter(kind, **({"model_path": onnx_model} if kind == "onnx" else {}))
