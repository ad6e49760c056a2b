"""Published grasp-model weights as qfaap checkpoints (``qfaap import-weights``).

Where such files are published (qfaap never downloads them):

* GR-ConvNet, Kumra et al. (github.com/skumra/robotic-grasping, ``trained-models/``, BSD-3): whole pickled
  ``inference.models.grconvnet3.GenerativeResnet`` models, e.g.
  ``cornell-randsplit-rgbd-grconvnet3-drop1-ch16/epoch_30_iou_0.97``;
* QFAAP, Lee et al. (github.com/clee-jaist/QFAAP, the Google Drive folders its README links): whole pickled
  ``inference.models.{grconvnet,ggcnn,ggcnn2}.GenerativeResnet`` models in the same format;
* GG-CNN / GG-CNN2, Morrison et al. (github.com/dougsm/ggcnn, release v0.1, ``ggcnn_weights_cornell.zip``):
  whole pickled ``models.ggcnn.GGCNN`` / ``models.ggcnn2.GGCNN2`` models and ``*_statedict.pt`` state dicts.

Each upstream layout maps one to one onto a qfaap network; the only change is that the four upstream head
convolutions (``pos_output``, ``cos_output``, ``sin_output``, ``width_output``) are one 4-channel convolution
in qfaap (:class:`qfaap.models._blocks.GraspHeads`). The inputs need no change either: the upstream code feeds
depth first, then RGB, with depth ``clip(d - mean(d), -1, 1)`` in metres and RGB ``/255`` minus one scalar
mean, both over the network crop, which is what every qfaap model does inside itself (SPEC §2). Their width
labels are the opening divided by half the input size (112 px at 224, 150 px at 300), qfaap's scale too.
The converted checkpoint records all of this under ``imported``, so a reader sees what the weights expect.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import torch
from torch import Tensor

from ..errors import CheckpointError
from .safe_pickle import describe
from .torchfile import StandIn, module_state_dict, read_torch_file

FORMATS = ("auto", "grconvnet", "ggcnn", "ggcnn2", "state-dict")
ARCHITECTURES = ("grconvnet", "ggcnn", "ggcnn2")
HEADS = ("pos_output", "cos_output", "sin_output", "width_output")
#: the input the upstream networks were trained on, which qfaap's preprocessing reproduces
PREPROCESS = {
    "channels": "depth first, then R, G, B (rgbd); depth alone (depth); R, G, B (rgb)",
    "depth": "clip(depth - mean(depth), -1, 1), metres, over the network crop",
    "rgb": "rgb / 255 - mean(rgb / 255), one scalar mean over the crop's three channels",
}
DEFAULT_INPUT_SIZE = {"grconvnet": 224, "ggcnn": 300, "ggcnn2": 300}
UPSTREAM_PROJECT = {
    "inference.models.grconvnet3": "skumra/robotic-grasping (GR-ConvNet)",
    "inference.models.grconvnet": "clee-jaist/QFAAP (GR-ConvNet)",
    "inference.models.ggcnn": "clee-jaist/QFAAP (GG-CNN)",
    "inference.models.ggcnn2": "clee-jaist/QFAAP (GG-CNN2)",
    "models.ggcnn": "dougsm/ggcnn (GG-CNN)",
    "models.ggcnn2": "dougsm/ggcnn (GG-CNN2)",
}


@dataclass
class UpstreamWeights:
    """What a published file holds, in its own layout."""

    architecture: str
    state_dict: "OrderedDict[str, Tensor]"
    kind: str                          # "whole model" or "state dict"
    upstream_class: str | None = None  # e.g. "inference.models.grconvnet3.GenerativeResnet"
    dropout: float | None = None       # the model's head dropout, when the file says (training only)


@dataclass
class Converted:
    """An upstream file turned into qfaap's layout and constructor arguments."""

    model_name: str
    model_kwargs: dict[str, Any]
    state_dict: "OrderedDict[str, Tensor]"
    imported: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- reading


def detect_architecture(state_dict: Mapping[str, Any]) -> str | None:
    """Which upstream layout a state dict has (by its layer names), or None."""
    keys = set(state_dict)
    if not {f"{h}.weight" for h in HEADS} <= keys:
        return None
    if {"res1.conv1.weight", "conv6.weight"} <= keys:
        return "grconvnet"
    if {"conv1.weight", "convt3.weight"} <= keys:
        return "ggcnn"
    if {"features.0.weight", "features.18.weight"} <= keys:
        return "ggcnn2"
    return None


def _dropout_of(model: StandIn) -> float | None:
    """The head dropout of a pickled GR-ConvNet (``dropout`` flag, ``dropout_pos.p``), checked: both come from
    the file, so a flag or probability that is not a plain number is a :class:`CheckpointError`."""
    if not hasattr(model, "dropout"):
        return None
    flag = model.dropout
    if type(flag) not in (bool, int, float):
        raise CheckpointError(f"the pickled {model.upstream} holds {describe(flag)} as its dropout flag, not a bool")
    if not flag:
        return 0.0
    head = (getattr(model, "_modules", None) or {}).get("dropout_pos")   # a dict: module_state_dict checked it
    if head is None:
        return None
    p = getattr(head, "p", 0.0)
    if type(p) not in (int, float) or not 0.0 <= p <= 1.0:
        raise CheckpointError(f"the pickled {model.upstream} holds {describe(p)} as its dropout probability")
    return float(p)


def read_upstream(path: str | Path, fmt: str = "auto") -> UpstreamWeights:
    """Read a published file (whole pickled model or state dict) without running it; ``fmt`` as in :data:`FORMATS`."""
    if fmt not in FORMATS:
        raise CheckpointError(f"unknown --format {fmt!r}; use one of {', '.join(FORMATS)}")
    obj = read_torch_file(path)
    if isinstance(obj, StandIn):
        kind, upstream_class, state, dropout = "whole model", obj.upstream, module_state_dict(obj), _dropout_of(obj)
    elif isinstance(obj, dict) and obj and all(isinstance(v, Tensor) for v in obj.values()):
        kind, upstream_class, state, dropout = "state dict", None, OrderedDict(obj), None
    elif isinstance(obj, dict) and obj.get("format") == "qfaap-checkpoint":
        raise CheckpointError(f"{path} is already a qfaap checkpoint: use it as it is")
    else:
        raise CheckpointError(f"{path} holds a {type(obj).__name__}, neither a pickled model nor a state dict")
    if fmt == "state-dict" and kind != "state dict":
        raise CheckpointError(f"{path} is a whole pickled model ({upstream_class}), not a state dict: "
                              "use --format auto")
    arch = detect_architecture(state)
    if arch is None:
        raise CheckpointError(f"{path}: its layers ({', '.join(list(state)[:4])}, ...) match none of the known "
                              f"layouts ({', '.join(ARCHITECTURES)})")
    if fmt in ARCHITECTURES and fmt != arch:
        raise CheckpointError(f"{path} holds a {arch} model, not {fmt} (--format {fmt}); use --format auto")
    return UpstreamWeights(arch, state, kind, upstream_class, dropout)


# --------------------------------------------------------------------------- layouts


def _heads(state: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """The four upstream head convolutions as qfaap's one 4-channel head (quality, cos, sin, width)."""
    return {"heads.conv.weight": torch.cat([state[f"{h}.weight"] for h in HEADS]),
            "heads.conv.bias": torch.cat([state[f"{h}.bias"] for h in HEADS])}


def _renamed(state: Mapping[str, Tensor], names: Mapping[str, str]) -> "OrderedDict[str, Tensor]":
    """Every non-head entry under its qfaap name (``names`` maps upstream layer prefixes)."""
    out: OrderedDict[str, Tensor] = OrderedDict()
    for key, value in state.items():
        layer, _, leaf = key.rpartition(".")
        if layer in HEADS:
            continue
        for old, new in names.items():
            if layer == old or layer.startswith(old + "."):
                out[new + layer[len(old):] + "." + leaf] = value
                break
        else:
            raise CheckpointError(f"unexpected layer {key!r} in an upstream layout")
    out.update(_heads(state))
    return out


def _grconvnet(state: Mapping[str, Tensor]) -> tuple[dict[str, Any], "OrderedDict[str, Tensor]"]:
    names = {"conv1": "encoder.0.0", "bn1": "encoder.0.1", "conv2": "encoder.1.0", "bn2": "encoder.1.1",
             "conv3": "encoder.2.0", "bn3": "encoder.2.1", "conv4": "decoder.0.0", "bn4": "decoder.0.1",
             "conv5": "decoder.1.0", "bn5": "decoder.1.1", "conv6": "decoder.2",
             **{f"res{i}": f"res.{i - 1}" for i in range(1, 6)}}
    w = state["conv1.weight"]
    return {"in_channels": int(w.shape[1]), "channel_size": int(w.shape[0])}, _renamed(state, names)


def _ggcnn(state: Mapping[str, Tensor]) -> tuple[dict[str, Any], "OrderedDict[str, Tensor]"]:
    names = {"conv1": "features.0", "conv2": "features.2", "conv3": "features.4",
             "convt1": "features.6", "convt2": "features.8", "convt3": "features.10"}
    w = state["conv1.weight"]
    return {"in_channels": int(w.shape[1]), "channel_size": int(w.shape[0])}, _renamed(state, names)


def _ggcnn2(state: Mapping[str, Tensor]) -> tuple[dict[str, Any], "OrderedDict[str, Tensor]"]:
    w = state["features.0.weight"]
    full = int(state["features.10.weight"].shape[0])
    return {"in_channels": int(w.shape[1]), "channel_size": full}, _renamed(state, {"features": "features"})


_LAYOUTS: dict[str, Callable[[Mapping[str, Tensor]], tuple[dict[str, Any], "OrderedDict[str, Tensor]"]]] = {
    "grconvnet": _grconvnet, "ggcnn": _ggcnn, "ggcnn2": _ggcnn2}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def convert(path: str | Path, fmt: str = "auto", *, input_size: int | None = None) -> Converted:
    """An upstream file as qfaap constructor arguments and a qfaap-layout state dict, with its provenance."""
    path = Path(path)
    up = read_upstream(path, fmt)
    try:
        kwargs, state = _LAYOUTS[up.architecture](up.state_dict)
    except (AttributeError, IndexError, KeyError, RuntimeError, TypeError) as exc:   # names or shapes off
        text = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:160]
        raise CheckpointError(f"{path}: its tensors do not have the names and shapes of a {up.architecture} model "
                              f"({type(exc).__name__}: {text})") from None
    if up.architecture == "grconvnet":
        kwargs["dropout"] = up.dropout or 0.0
    size = int(input_size or DEFAULT_INPUT_SIZE[up.architecture])
    kwargs["input_size"] = size
    module = (up.upstream_class or "").rpartition(".")[0]
    imported = {
        "file": path.name, "sha256": _sha256(path), "kind": up.kind, "architecture": up.architecture,
        "upstream_class": up.upstream_class, "project": UPSTREAM_PROJECT.get(module),
        "dropout": up.dropout, "preprocess": dict(PREPROCESS),
        "width_scale_px": size / 2.0,
        "width_note": "labels are opening / (input_size / 2); the upstream evaluation decodes the width map x 150 "
                      "at every size (qfaap eval --o-acc-protocol reference reproduces it)",
    }
    return Converted(up.architecture, kwargs, state, imported)


def import_weights(src: str | Path, out: str | Path, fmt: str = "auto", *, input_size: int | None = None
                   ) -> tuple[Path, Converted]:
    """Convert a published file into a weights-only qfaap checkpoint at ``out`` (atomically); returns its path.

    The checkpoint rebuilds the network from its recorded name and arguments and records the provenance,
    the preprocessing and the width scale under ``imported``.
    """
    from .checkpoint import save_checkpoint
    from ._registry import create_model

    conv = convert(src, fmt, input_size=input_size)
    where = f"{src}: the weights do not fit qfaap's {conv.model_name} {conv.model_kwargs}"
    try:
        # the network is laid out on the meta device first (no memory), so a file whose first layer claims
        # thousands of channels is refused before it could ask for gigabytes: the real model is built only
        # once every tensor it needs is in the file, at its shape
        with torch.device("meta"):
            shell = create_model(conv.model_name, **conv.model_kwargs)
        want = {k: tuple(v.shape) for k, v in shell.state_dict().items()}
        got = {k: tuple(v.shape) for k, v in conv.state_dict.items()}
        if want != got:
            diff = sorted(set(want.items()) ^ set(got.items()))[:2]
            raise CheckpointError(f"{where} (layers and shapes differ: {diff})")
        model = create_model(conv.model_name, **conv.model_kwargs)
        model.load_state_dict(conv.state_dict, strict=True)
    except (RuntimeError, ValueError) as exc:
        if isinstance(exc, CheckpointError):
            raise
        first = " ".join(str(exc).strip().splitlines()[:2])[:300]
        raise CheckpointError(f"{where} ({first})") from None
    return save_checkpoint(out, model, imported=conv.imported), conv
