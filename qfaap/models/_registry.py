"""The model registry (timm-like): ``@register_model``, ``create_model``, ``list_models``."""

from __future__ import annotations

import fnmatch
from typing import Any, Callable

from ..errors import ConfigError
from .base import MODALITY_CHANNELS, GraspModel

_ENTRYPOINTS: dict[str, Callable[..., GraspModel]] = {}


def register_model(fn: Callable[..., GraspModel]) -> Callable[..., GraspModel]:
    """Register ``fn(in_channels=3, **kw) -> GraspModel`` under its function name."""
    name = fn.__name__
    if name in _ENTRYPOINTS:
        raise RuntimeError(f"model {name!r} registered twice")
    _ENTRYPOINTS[name] = fn
    return fn


def list_models(pattern: str | None = None) -> list[str]:
    """Registered model names (sorted), optionally filtered by a shell-style pattern."""
    names = sorted(_ENTRYPOINTS)
    return [n for n in names if fnmatch.fnmatch(n, pattern)] if pattern else names


def is_model(name: str) -> bool:
    return name in _ENTRYPOINTS


def create_model(name: str, in_channels: int | None = 3, *, modality: str | None = None,
                 depth_kind: str = "distance", **kwargs: Any) -> GraspModel:
    """Build a registered model.

    Args:
        name: one of :func:`list_models` (e.g. ``"grconvnet"``).
        in_channels: 3 (rgb), 1 (depth) or 4 (rgbd, depth first).
        modality: alternative to ``in_channels`` (``"rgb"``, ``"depth"``, ``"rgbd"``).
        depth_kind: what the depth channel holds (:mod:`qfaap.models.depth`); only a depth or rgbd model
            may have ``"height"``.
        **kwargs: model options (``channel_size``, ``dropout``, ``input_size`` …);
            those set to ``None`` are dropped, so optional CLI flags do not
            break models that lack them.

    The returned model records ``model_name`` and ``model_kwargs`` so a
    checkpoint can rebuild it.
    """
    if name not in _ENTRYPOINTS:
        raise ConfigError(f"unknown model {name!r}; known models: {', '.join(list_models())}")
    if modality is not None:
        if modality not in MODALITY_CHANNELS:
            raise ConfigError(f"unknown modality {modality!r}; use one of {', '.join(MODALITY_CHANNELS)}")
        from_modality = MODALITY_CHANNELS[modality]
        if in_channels not in (None, 3, from_modality):
            raise ConfigError(f"modality {modality!r} has {from_modality} channels, not in_channels={in_channels}")
        in_channels = from_modality
    if in_channels is None:
        in_channels = 3
    if in_channels not in MODALITY_CHANNELS.values():
        raise ConfigError(f"in_channels={in_channels} is not supported; use 1 (depth), 3 (rgb) or 4 (rgbd)")
    kwargs = {k: v for k, v in kwargs.items() if v is not None}
    try:
        model = _ENTRYPOINTS[name](in_channels=in_channels, **kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"model {name!r}: {exc}") from None
    model.model_name = name
    model.model_kwargs = {"in_channels": int(in_channels), **kwargs}
    try:
        model.depth_kind = depth_kind
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    if depth_kind != "distance" and model.modality == "rgb":
        raise ConfigError(f"depth_kind {depth_kind!r} needs a model that reads depth; {name} here reads rgb")
    return model
