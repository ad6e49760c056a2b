"""The interface every grasp network of the zoo implements.

A :class:`GraspModel` takes RGB in [0, 1] (B×3×H×W) and/or depth in metres
(B×1×H×W) and returns :class:`GraspMaps`: the four raw maps (quality,
cos 2θ, sin 2θ, width), each B×1×H×W at the input size, with no output
activation. The model-specific normalisation happens inside
:meth:`GraspModel.preprocess`, differentiably, so attack code works in pixel
space and never needs to know it (SPEC §2).
"""

from __future__ import annotations

import contextlib
import functools
import inspect
from typing import Any, Callable, Iterator, Literal, NamedTuple, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .depth import check_depth_kind, depth_input

Modality = Literal["rgb", "depth", "rgbd"]

#: input channels of each modality (rgbd stacks depth first, as the reference)
MODALITY_CHANNELS: dict[str, int] = {"depth": 1, "rgb": 3, "rgbd": 4}
CHANNELS_MODALITY: dict[int, str] = {v: k for k, v in MODALITY_CHANNELS.items()}


class GraspMaps(NamedTuple):
    """The four pixel-wise outputs, each B×1×H×W, raw (no activation)."""

    quality: Tensor
    cos: Tensor
    sin: Tensor
    width: Tensor

    def stack(self) -> Tensor:
        """The maps as one B×4×H×W tensor, in the order of the dataset targets."""
        return torch.cat(tuple(self), dim=1)


def modality_from_channels(in_channels: int) -> str:
    try:
        return CHANNELS_MODALITY[int(in_channels)]
    except KeyError:
        raise ValueError(
            f"in_channels={in_channels} is not a known modality; use 1 (depth), 3 (rgb) or 4 (rgbd)"
        ) from None


def normalise_rgb(rgb: Tensor) -> Tensor:
    """The reference RGB normalisation in [0, 1] units: subtract each image's mean over all channels."""
    return rgb - rgb.mean(dim=(1, 2, 3), keepdim=True)


def normalise_depth(depth: Tensor) -> Tensor:
    """The reference depth normalisation: ``clip(depth - per-image mean, -1, 1)`` (metres)."""
    return depth_input(depth, "distance")


def _recording_constructor(init: Callable[..., None]) -> Callable[..., None]:
    """``init`` that also records its arguments as ``model_kwargs`` when it is the built class's own constructor,
    so a model made as ``GRConvNet(4, channel_size=16)`` saves a checkpoint that rebuilds it."""
    signature = inspect.signature(init)

    @functools.wraps(init)
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        init(self, *args, **kwargs)
        if type(self).__init__ is __init__:   # not a base class's constructor called through super()
            bound = signature.bind(self, *args, **kwargs)
            self.model_kwargs = dict(list(bound.arguments.items())[1:])

    return __init__


class GraspModel(nn.Module):
    """Base class: preprocessing, input checks and the common attributes.

    Subclasses build their layers in ``__init__`` and implement
    :meth:`forward_features`, which maps the normalised C×H×W input to a
    B×4×H×W tensor of raw maps.

    Attributes:
        modality: ``"rgb"``, ``"depth"`` or ``"rgbd"``.
        in_channels: 3, 1 or 4.
        input_size: the side length the model is meant to run at (300 for
            GG-CNN/GG-CNN2, 224 otherwise); the CNNs accept other sizes that are
            a multiple of :attr:`size_multiple`.
        size_multiple: H and W must be a multiple of this.
        model_name / model_kwargs: the registry name and the constructor arguments, recorded however the
            model is built (``create_model`` or the class itself); a checkpoint rebuilds the model from them.
        depth_kind: what the depth channel holds (:mod:`qfaap.models.depth`): ``"distance"`` (the stored
            depth minus its mean, the reference's) or ``"height"`` (above the table fitted to the depth);
            the checkpoint records it. Callers always pass depth in metres.
    """

    #: overridden by subclasses whose arithmetic needs it (GG-CNN: 12)
    size_multiple: int = 1
    #: the name :func:`qfaap.models.create_model` builds this class under (each model class sets it)
    registry_name: str = ""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "__init__" in cls.__dict__:
            cls.__init__ = _recording_constructor(cls.__dict__["__init__"])

    def __init__(self, in_channels: int = 3, input_size: int = 224):
        super().__init__()
        self.modality: str = modality_from_channels(in_channels)
        self.in_channels: int = int(in_channels)
        self.input_size: int = int(input_size)
        self.model_name: str = type(self).registry_name or type(self).__name__.lower()
        self.model_kwargs: dict = {}
        self._depth_kind = "distance"
        if self.input_size < 1 or self.input_size % self.size_multiple:
            raise ValueError(f"{type(self).__name__} needs an input size that is a multiple of "
                             f"{self.size_multiple}, got input_size={input_size}")

    @property
    def depth_kind(self) -> str:
        return self._depth_kind

    @depth_kind.setter
    def depth_kind(self, kind: str) -> None:
        self._depth_kind = check_depth_kind(kind)

    # -- preprocessing -----------------------------------------------------
    def preprocess(self, rgb: Tensor | None, depth: Tensor | None = None) -> Tensor:
        """Pixel-space inputs → the normalised network input (differentiable)."""
        parts: list[Tensor] = []
        if self.modality in ("depth", "rgbd"):
            if depth is None:
                raise ValueError(f"{self.model_name} ({self.modality}) needs a depth input (B×1×H×W, metres)")
            if depth.dim() != 4 or depth.shape[1] != 1:
                raise ValueError(f"depth must be B×1×H×W, got {tuple(depth.shape)}")
            parts.append(depth_input(depth, self.depth_kind))
        if self.modality in ("rgb", "rgbd"):
            if rgb is None:
                raise ValueError(f"{self.model_name} ({self.modality}) needs an rgb input (B×3×H×W in [0, 1])")
            if rgb.dim() != 4 or rgb.shape[1] != 3:
                raise ValueError(f"rgb must be B×3×H×W, got {tuple(rgb.shape)}")
            parts.append(normalise_rgb(rgb))
        if len(parts) == 2 and parts[0].shape[-2:] != parts[1].shape[-2:]:
            raise ValueError(f"rgb {tuple(rgb.shape)} and depth {tuple(depth.shape)} differ in size")
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)

    def check_size(self, height: int, width: int) -> None:
        m = self.size_multiple
        if height % m or width % m:
            raise ValueError(
                f"{self.model_name} needs an input size that is a multiple of {m}, got {height}×{width}"
                f" (its default is {self.input_size})"
            )

    # -- forward -------------------------------------------------------------
    def forward_features(self, x: Tensor) -> Tensor:  # pragma: no cover - abstract
        """Normalised B×C×H×W input → B×4×H×W raw maps."""
        raise NotImplementedError

    def forward(self, rgb: Tensor | None = None, depth: Tensor | None = None) -> GraspMaps:
        """RGB in [0, 1] and/or depth in metres → :class:`GraspMaps` at the input size."""
        if self.modality == "depth" and depth is None and rgb is not None and rgb.shape[1] == 1:
            raise ValueError(f"{self.model_name} is a depth model: call it as model(None, depth) or model(depth=...)")
        x = self.preprocess(rgb, depth)
        self.check_size(x.shape[-2], x.shape[-1])
        out = self.forward_features(x)
        return GraspMaps(*out.split(1, dim=1))

    @torch.inference_mode()
    def predict(self, rgb: Tensor | None = None, depth: Tensor | None = None) -> GraspMaps:
        """Prediction-only pass: eval mode, ``inference_mode``; restores the training flag."""
        was_training = self.training
        self.eval()
        try:
            return self(rgb, depth)
        finally:
            self.train(was_training)

    @property
    def inputs(self) -> str:
        """What the model reads, for log lines: ``"rgb, 224px"``, ``"rgbd, height depth, 224px"``."""
        kind = f", {self.depth_kind} depth" if self.modality != "rgb" else ""
        return f"{self.modality}{kind}, {self.input_size}px"

    def extra_repr(self) -> str:
        kind = f", depth_kind={self.depth_kind}" if self.modality != "rgb" else ""
        return f"modality={self.modality}, input_size={self.input_size}{kind}"


def _as_target_list(target: Tensor | Sequence[Tensor]) -> list[Tensor]:
    if isinstance(target, Tensor):
        if target.dim() != 4 or target.shape[1] != 4:
            raise ValueError(f"target must be B×4×H×W (quality, cos, sin, width), got {tuple(target.shape)}")
        return list(target.split(1, dim=1))
    target = list(target)
    if len(target) != 4:
        raise ValueError(f"target must hold 4 maps, got {len(target)}")
    return target


LOSS_TERMS = ("quality", "cos", "sin", "width")


def compute_loss(
    maps: GraspMaps | Sequence[Tensor],
    target: Tensor | Sequence[Tensor],
    kind: str = "smooth_l1",
) -> dict[str, Tensor]:
    """The training loss (paper Eq. 1–3): one loss per map, summed without weights.

    ``kind`` is ``"smooth_l1"`` (β = 1, SPEC §9 default for every model) or
    ``"mse"`` (what the reference trains TF-Grasp with). Returns a dict with the
    total under ``"loss"`` and each term under ``"quality"``, ``"cos"``,
    ``"sin"``, ``"width"``. Shapes must match exactly (no broadcasting).
    """
    if kind == "smooth_l1":
        fn = F.smooth_l1_loss
    elif kind == "mse":
        fn = F.mse_loss
    else:
        raise ValueError(f"unknown loss kind {kind!r}; use 'smooth_l1' or 'mse'")
    maps = list(maps)
    targets = _as_target_list(target)
    if len(maps) != 4:
        raise ValueError(f"maps must hold 4 tensors, got {len(maps)}")
    out: dict[str, Tensor] = {}
    for name, pred, tgt in zip(LOSS_TERMS, maps, targets):
        if pred.shape != tgt.shape:
            raise ValueError(f"{name} map has shape {tuple(pred.shape)} but its target {tuple(tgt.shape)}")
        out[name] = fn(pred, tgt.to(pred.dtype))
    out["loss"] = out["quality"] + out["cos"] + out["sin"] + out["width"]
    return out


@contextlib.contextmanager
def frozen(model: nn.Module, eval_mode: bool = False) -> Iterator[nn.Module]:
    """Freeze every parameter (``requires_grad=False``) for the block, then restore each flag.

    Attack loops use it so backward computes input gradients only (SPEC §11:
    weight gradients cost +50 % per step on CPU). With ``eval_mode=True`` the
    model is also put in eval mode and its training flag restored afterwards.
    """
    params = list(model.parameters())
    flags = [p.requires_grad for p in params]
    was_training = model.training
    try:
        for p in params:
            p.requires_grad_(False)
        if eval_mode:
            model.eval()
        yield model
    finally:
        for p, flag in zip(params, flags):
            p.requires_grad_(flag)
        if eval_mode:
            model.train(was_training)
