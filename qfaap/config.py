"""YAML configs mapped onto flat dataclasses, with every field overridable by a flag.

A command declares one dataclass. :func:`add_config_args` turns its fields into
``--field-name`` flags (defaults suppressed, so only flags the user typed
override the file); :func:`config_from_args` reads ``--config FILE`` with
``yaml.safe_load``, rejects unknown keys (listing the valid ones), applies the
flags and type-checks every value.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import types
import typing
from pathlib import Path
from typing import Any, Literal, Mapping, TypeVar, get_args, get_origin

import yaml

from .errors import ConfigError, short_repr
from .runtime.compile import COMPILE_HELP
from .runtime.precision import PRECISION_HELP

T = TypeVar("T")


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(get_args(tp)) == 2:
            return args[0], True
    return tp, False


def _coerce(name: str, value: Any, tp: Any) -> Any:
    """Check/convert ``value`` for field ``name`` of type ``tp``; raise ConfigError naming both."""
    inner, optional = _unwrap_optional(tp)
    if value is None:
        if optional:
            return None
        raise ConfigError(f"config key {name!r} must not be empty")
    origin = get_origin(inner)
    if origin is Literal:
        choices = get_args(inner)
        if value not in choices:
            raise ConfigError(f"config key {name!r} = {short_repr(value)} is not one of "
                              f"{', '.join(map(str, choices))}")
        return value
    if origin in (list, tuple):
        (elem,) = get_args(inner)[:1] or (str,)
        if isinstance(value, (str, int, float)):
            value = [value]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key {name!r} must be a list, got {short_repr(value)}")
        return [_coerce(name, v, elem) for v in value]
    if inner is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "yes", "1", "false", "no", "0"):
            return value.lower() in ("true", "yes", "1")
        raise ConfigError(f"config key {name!r} must be true or false, got {short_repr(value)}")
    if inner is int:
        if isinstance(value, bool) or not isinstance(value, (int, str)) or (
            isinstance(value, str) and not value.lstrip("-").isdigit()
        ):
            raise ConfigError(f"config key {name!r} must be an integer, got {short_repr(value)}")
        return int(value)
    if inner is float:
        try:
            if isinstance(value, bool):
                raise ValueError
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"config key {name!r} must be a number, got {short_repr(value)}") from None
    if inner is str:
        if isinstance(value, os.PathLike):   # a pathlib.Path from Python code is the path it names
            value = os.fspath(value)
        if not isinstance(value, (str, int, float)) or isinstance(value, bool):
            raise ConfigError(f"config key {name!r} must be a string, got {short_repr(value)}")
        return str(value)
    return value


def _flag_type(tp: Any):
    inner, _ = _unwrap_optional(tp)
    origin = get_origin(inner)
    if origin is Literal:
        return str, list(map(str, get_args(inner))), None
    if origin in (list, tuple):
        (elem,) = get_args(inner)[:1] or (str,)
        return (_flag_type(elem)[0]), None, "+"
    if inner in (int, float, str):
        return inner, None, None
    return str, None, None


def add_config_args(parser: argparse.ArgumentParser, cls: type, *, help_prefix: str = "") -> None:
    """Add ``--config`` and one ``--field-name`` flag per dataclass field to ``parser``."""
    parser.add_argument("--config", type=Path, default=None, help="YAML config file (flags override it)")
    hints = _field_types(cls)
    for f in dataclasses.fields(cls):
        if f.metadata.get("cli", True) is False:
            continue
        flag = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)  # type: ignore[misc]
        help_text = f.metadata.get("help", "")
        if "default" not in help_text:
            help_text = f"{help_text} (default: {default})"
        help_text = f"{help_prefix}{help_text}".strip()
        inner, _ = _unwrap_optional(hints[f.name])
        if inner is bool:
            parser.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction,
                                default=argparse.SUPPRESS, help=help_text)
            continue
        ftype, choices, nargs = _flag_type(hints[f.name])
        kwargs: dict[str, Any] = dict(dest=f.name, type=ftype, default=argparse.SUPPRESS, help=help_text)
        if choices:
            kwargs["choices"] = choices
        if nargs:
            kwargs["nargs"] = nargs
        if f.metadata.get("metavar"):   # the field's own placeholder in --help (default: its name)
            kwargs["metavar"] = f.metadata["metavar"]
        parser.add_argument(flag, **kwargs)


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping with ``safe_load``; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {path} is not UTF-8 text (byte {exc.start} is 0x{exc.object[exc.start]:02x})"
                          ) from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    except RecursionError:   # the parser is recursive: thousands of nested brackets exhaust Python's stack
        raise ConfigError(f"config file {path} nests its values too deep to be a config") from None
    except ValueError as exc:   # an integer of more digits than Python converts (4300)
        raise ConfigError(f"config file {path} is not a usable config: {str(exc).splitlines()[0][:120]}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping of keys to values")
    return data


def build_config(cls: type[T], values: Mapping[str, Any], *, source: str = "config") -> T:
    """Construct ``cls`` from ``values``; unknown keys are an error that lists the valid ones."""
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    unknown = sorted(set(values) - set(names), key=str)   # a YAML file may mix number and string keys
    if unknown:
        shown = ", ".join(k[:60] if isinstance(k, str) else short_repr(k) for k in unknown)[:300]
        raise ConfigError(f"{source}: unknown key(s) {shown}; valid keys: {', '.join(names)}")
    hints = _field_types(cls)
    try:
        coerced = {k: _coerce(k, v, hints[k]) for k, v in values.items()}
    except ConfigError as exc:   # name the file (or "command line") the value came from
        raise ConfigError(f"{source}: {exc}") from None
    try:
        return cls(**coerced)
    except TypeError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_config(cls: type[T], path: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> T:
    """Defaults of ``cls`` ← YAML file ← ``overrides`` (later wins)."""
    values: dict[str, Any] = {}
    source = "config"
    if path is not None:
        values.update(read_yaml(path))
        source = str(path)
    cfg = build_config(cls, values, source=source)
    if overrides:
        merged = dataclasses.asdict(cfg)  # type: ignore[call-overload]
        merged.update(overrides)
        cfg = build_config(cls, merged, source="command line")
    return cfg


def config_from_args(cls: type[T], args: argparse.Namespace) -> T:
    """Resolve the config of a command from its parsed ``args``."""
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    overrides = {k: v for k, v in vars(args).items() if k in names}
    return load_config(cls, getattr(args, "config", None), overrides)


def config_to_yaml(cfg: Any) -> str:
    """The resolved config as YAML (what a run folder records)."""
    return yaml.safe_dump(dataclasses.asdict(cfg), sort_keys=False)


# --------------------------------------------------------------------------- fields several configs share
# One definition of each setting that more than one command's config carries (type alias, default, help),
# so the commands cannot drift apart. Each function returns a dataclass ``field``; use it as
# ``device: str = device_field()``. A config whose setting means something narrower passes its own help.

#: the held-out split every command uses unless told otherwise: image-wise 90/10 after a shuffle with seed
#: 123, which selects the same images as the GR-ConvNet / QFAAP scripts
DEFAULT_SPLIT = {"split_mode": "image", "split_ratio": 0.9, "split_seed": 123}
#: the dataset loaders (``qfaap.data.build_dataset``)
DatasetName = Literal["cornell", "jacquard", "ocid"]
#: the held-out split kinds of the loaders
SplitMode = Literal["image", "object", "official"]
DEVICE_HELP = "auto, cpu, cuda or cuda:N"
#: the help of every command's ``checkpoint`` field that falls back on the shipped default model
CHECKPOINT_HELP = ("trained model checkpoint, or a shipped model's name such as grconvnet-real (default: the shipped "
                   "default model, qfaap.shipped)")
#: what a command's ``patch`` falls back on (qfaap.shipped.resolve_model_files)
SHIPPED_PATCH_NOTE = "default: the shipped AQP when the checkpoint is a shipped model"


def setting(default: Any, help: str, **metadata: Any) -> Any:
    """A config field with a default (a list default is copied per instance) and its ``--flag`` help."""
    meta = {"help": help, **metadata}
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def checkpoint_field() -> Any:
    """``checkpoint``: the model a command runs on; empty means the shipped default model."""
    return setting("", CHECKPOINT_HELP)


def patch_field(default: str | None, what: str) -> Any:
    """``patch``: the AQP (``what`` says which files); empty means the shipped model's own AQP."""
    return setting(default, f"{what} ({SHIPPED_PATCH_NOTE})")


def device_field(help: str = DEVICE_HELP) -> Any:
    """``device``: ``auto`` (CUDA when available, else CPU), ``cpu``, ``cuda`` or ``cuda:N``."""
    return setting("auto", help)


def precision_field() -> Any:
    """``precision``: ``auto``, ``fp32`` or ``bf16`` of the network passes (:mod:`qfaap.runtime.precision`)."""
    return setting("auto", PRECISION_HELP)


def compile_field() -> Any:
    """``compile``: opt-in ``torch.compile`` of the network's forward (:mod:`qfaap.runtime.compile`); off by default."""
    return setting(False, COMPILE_HELP)


def threads_field(default: int | None = None, help: str = "torch intra-op threads (default: torch's)") -> Any:
    """``threads``: torch intra-op threads of the command's process (None: leave torch's choice)."""
    return setting(default, help)


def num_workers_field(default: int = 0, help: str = "DataLoader workers") -> Any:
    return setting(default, help)


def channels_last_field(help: str = "NHWC model and inputs on CPU") -> Any:
    return setting(True, help)


# A frozen model is scored on the split it was held out from: these default to None, meaning "the
# checkpoint's training config" (qfaap.attack.scoring.resolve_split fills them in).
def checkpoint_dataset_field() -> Any:
    return setting(None, "dataset loader (default: the checkpoint's training dataset)")


def checkpoint_root_field() -> Any:
    return setting(None, "dataset folder (default: the checkpoint's)")


def checkpoint_split_mode_field() -> Any:
    return setting(None, f"train/test split (default: the checkpoint's, else {DEFAULT_SPLIT['split_mode']})")


def checkpoint_split_ratio_field() -> Any:
    return setting(None, f"training fraction (default: the checkpoint's, else {DEFAULT_SPLIT['split_ratio']})")


def checkpoint_split_seed_field() -> Any:
    return setting(None, f"split shuffle seed (default: the checkpoint's, else {DEFAULT_SPLIT['split_seed']})")
