"""Safe checkpoints (SPEC §9): one plain dict per file, read with ``weights_only=True``.

A checkpoint holds the format tag and version, the model's registry name and
constructor kwargs, its modality, input size and depth kind, the training config, the
metrics and the ``state_dict``; any further entries (optimiser state, RNG
state, step counters) ride along as plain data. Whole modules are never
pickled, so loading never executes code from the file and a model is rebuilt
from the file alone through :func:`qfaap.models.create_model`.
"""

from __future__ import annotations

import io
import os
import pickle
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import nn

from ..errors import CheckpointError, ConfigError, short_repr
from ..fileio import atomic_write_bytes
from ._registry import create_model, is_model
from .base import GraspModel
from .depth import DEPTH_KINDS

FORMAT = "qfaap-checkpoint"
FORMAT_VERSION = 1
#: keys every checkpoint has (the extra keys of a training checkpoint are optional)
REQUIRED_KEYS = ("format", "format_version", "model_name", "model_kwargs", "modality", "input_size", "state_dict")


def unwrap_model(model: nn.Module) -> GraspModel:
    """The GraspModel inside DistributedDataParallel / DataParallel / torch.compile wrappers."""
    while True:
        if hasattr(model, "module") and isinstance(model.module, nn.Module):
            model = model.module
        elif hasattr(model, "_orig_mod") and isinstance(model._orig_mod, nn.Module):
            model = model._orig_mod
        else:
            break
    if not isinstance(model, GraspModel):
        raise TypeError(f"expected a qfaap GraspModel, got {type(model).__name__}")
    return model


def check_rebuildable(m: GraspModel) -> None:
    """Refuse, in one line, a model that ``create_model(model_name, **model_kwargs)`` would not rebuild.

    Every checkpoint written must load: the recorded name has to be registered and the recorded arguments
    have to give the same layers (names and shapes) as the model saved.
    """
    where = f"{type(m).__name__} (model_name {m.model_name!r}, model_kwargs {m.model_kwargs})"
    if not is_model(m.model_name):
        raise CheckpointError(f"cannot save {where}: {m.model_name!r} is not a registered model, so the checkpoint "
                              "could not be loaded; build it with qfaap.models.create_model")
    try:
        rebuilt = create_model(m.model_name, **m.model_kwargs)
    except ConfigError as exc:
        raise CheckpointError(f"cannot save {where}: its recorded arguments do not rebuild it ({exc})") from None
    want = {k: tuple(v.shape) for k, v in m.state_dict().items()}
    got = {k: tuple(v.shape) for k, v in rebuilt.state_dict().items()}
    if want != got:
        diff = sorted(set(want.items()) ^ set(got.items()))[:2]
        raise CheckpointError(f"cannot save {where}: its recorded arguments rebuild other layers ({diff}), so the "
                              "checkpoint would not load; build it with qfaap.models.create_model")


def checkpoint_dict(model: nn.Module, *, train_config: Mapping[str, Any] | None = None,
                    metrics: Mapping[str, Any] | None = None, **extra: Any) -> dict[str, Any]:
    """The plain dict :func:`save_checkpoint` writes (weights copied to CPU); refuses a model it could not rebuild."""
    m = unwrap_model(model)
    check_rebuildable(m)
    reserved = set(REQUIRED_KEYS) | {"in_channels", "depth_kind", "train_config", "metrics"}
    clash = reserved & set(extra)
    if clash:
        raise ValueError(f"checkpoint extra keys clash with reserved ones: {', '.join(sorted(clash))}")
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model_name": m.model_name,
        "model_kwargs": dict(m.model_kwargs),
        "modality": m.modality,
        "in_channels": m.in_channels,
        "input_size": m.input_size,
        "depth_kind": m.depth_kind,
        "train_config": dict(train_config or {}),
        "metrics": dict(metrics or {}),
        "state_dict": {k: v.detach().cpu() for k, v in m.state_dict().items()},
        **extra,
    }


def widened_to_depth(rgb_state: Mapping[str, torch.Tensor], target: Mapping[str, torch.Tensor]
                     ) -> dict[str, torch.Tensor]:
    """``rgb_state`` fitted to an rgbd model's ``target`` state: a weight that reads 3 input channels where the
    model reads 4 gains a zero depth channel in front (rgbd stacks depth first), so the widened model computes
    what the rgb one did, whatever the depth."""
    out = dict(rgb_state)
    for key, w in rgb_state.items():
        want = target.get(key)
        if (want is not None and w.dim() >= 2 and w.shape[1] == 3 and want.shape[1] == 4
                and w.shape[0] == want.shape[0] and w.shape[2:] == want.shape[2:]):
            out[key] = torch.cat([torch.zeros_like(w[:, :1]), w], dim=1)
    return out


def save_checkpoint(path: str | os.PathLike, model: nn.Module, **extra: Any) -> Path:
    """Write a checkpoint atomically (temporary file in the same folder, then rename).

    ``extra`` may hold ``train_config`` and ``metrics`` (dicts) and any further
    plain data (tensors, numbers, strings, lists, dicts), e.g. an optimiser
    ``state_dict``. A killed save leaves the previous file intact.
    """
    data = checkpoint_dict(model, **extra)
    buf = io.BytesIO()
    torch.save(data, buf)
    return atomic_write_bytes(path, buf.getvalue())


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0].split(". ")[0][:200] if text else type(exc).__name__


def read_checkpoint(path: str | os.PathLike, map_location: Any = "cpu") -> dict[str, Any]:
    """Read and validate a checkpoint file into its dict (``weights_only=True``)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        if "weights only" in str(exc).lower():
            raise CheckpointError(
                f"{path} is not a qfaap checkpoint: it holds pickled objects other than plain data"
                " (a whole pickled model?), which qfaap refuses to load") from None
        raise CheckpointError(f"{path} is truncated or not a torch checkpoint ({_first_line(exc)})") from None
    except Exception as exc:  # torch raises RuntimeError, KeyError, EOFError … on damaged files
        raise CheckpointError(f"{path} is truncated or not a torch checkpoint ({_first_line(exc)})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a qfaap checkpoint (no '{FORMAT}' format tag)")
    version = data.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format version {version!r}; this qfaap reads up to {FORMAT_VERSION}")
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise CheckpointError(f"{path} lacks the checkpoint key(s) {', '.join(missing)}")
    return data


def _check_layout(name: str, kwargs: dict, state: Any, source: str) -> None:
    """Refuse weights that do not fit the network ``kwargs`` describe, before the network takes any memory.

    The network is laid out on the meta device (shapes, no storage), so model_kwargs that claim thousands
    of channels beside small weights are a one-line error, not gigabytes. A constructor that computes with
    tensor values (TF-Grasp's drop-path rates) cannot run there; its weights are checked once it is built.
    """
    try:
        with torch.device("meta"):
            shell = create_model(name, **kwargs)
    except (ConfigError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{source}: cannot rebuild {name!r} from {short_repr(kwargs)}: {exc}") from None
    except (NotImplementedError, RuntimeError):
        return
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{source}: state_dict must be a dict of tensors, got {type(state).__name__}")
    want = {k: tuple(v.shape) for k, v in shell.state_dict().items()}
    got = {str(k): tuple(v.shape) for k, v in state.items()}
    if want != got:
        diff = sorted(set(want.items()) ^ set(got.items()))[:2]
        raise CheckpointError(f"{source}: weights do not fit {name!r} {short_repr(kwargs)} (layers and shapes "
                              f"differ: {diff})")


def model_from_checkpoint(data: Mapping[str, Any], source: str = "checkpoint") -> GraspModel:
    """Rebuild the model a checkpoint dict describes and load its weights."""
    name = data["model_name"]
    if not isinstance(name, str) or not is_model(name):
        raise CheckpointError(f"{source} names an unknown model {name!r}")
    kwargs = data["model_kwargs"]
    if not isinstance(kwargs, dict):
        raise CheckpointError(f"{source}: model_kwargs must be a dict, got {type(kwargs).__name__}")
    shown = short_repr(kwargs)
    _check_layout(name, kwargs, data["state_dict"], source)
    try:
        model = create_model(name, **kwargs)
    except (ConfigError, ValueError, TypeError, RuntimeError) as exc:   # RuntimeError: torch out of memory
        raise CheckpointError(f"{source}: cannot rebuild {name!r} from {shown}: {_first_line(exc)}") from None
    kind = data.get("depth_kind", "distance")   # written since issue 37; older files held distance
    try:
        model.depth_kind = kind
    except ValueError:
        raise CheckpointError(f"{source}: depth_kind {short_repr(kind)} is not one of {', '.join(DEPTH_KINDS)}"
                              ) from None
    try:
        model.load_state_dict(data["state_dict"], strict=True)
    except (RuntimeError, TypeError, AttributeError) as exc:
        first = str(exc).strip().splitlines()
        raise CheckpointError(
            f"{source}: weights do not fit {name!r} ({' '.join(first[:2])[:300]})") from None
    return model


def load_checkpoint(path: str | os.PathLike, device: str | torch.device | None = None
                    ) -> tuple[GraspModel, dict[str, Any]]:
    """Load a checkpoint: ``(model, info)``.

    The model is rebuilt from the file alone, moved to ``device`` (CPU when
    None) and put in eval mode. ``info`` is the checkpoint dict without its
    ``state_dict`` (model name/kwargs, modality, input size, train config,
    metrics and any extra entries such as the optimiser state).
    """
    data = read_checkpoint(path)
    model = model_from_checkpoint(data, source=str(path))
    model.to(device if device is not None else "cpu").eval()
    info = {k: v for k, v in data.items() if k != "state_dict"}
    return model, info
