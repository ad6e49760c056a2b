"""The ``train-model`` settings, importable without torch (so ``qfaap --help`` stays fast)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import PurePath
from typing import Any, Literal, get_args

from ..config import (DEFAULT_SPLIT, DatasetName, SplitMode, channels_last_field, compile_field, device_field,
                      num_workers_field, precision_field, setting)
from ..errors import ConfigError
from ..runtime.precision import check_precision

LossKind = Literal["smooth_l1", "mse"]


def _f(default: Any, help: str, **kw: Any) -> Any:
    return field(default=default, metadata={"help": help, **kw})


@dataclass
class TrainConfig:
    """Everything ``qfaap train-model`` needs; every field is a YAML key and a ``--flag``."""

    dataset: DatasetName = _f("cornell", "dataset format")
    root: str | None = _f(None, "dataset root folder")
    mix: list[str] = setting([], "extra training sources, each DATASET:ROOT[:REPEAT][:GxG]: the training split of "
                                 "each (same split settings) joins every pass REPEAT times (default 1), with :GxG "
                                 "(e.g. :3x3) as mosaics of G x G images shrunk G times; held-out scoring stays on "
                                 "--dataset (default: none)", metavar="SPEC")
    mix_split: Literal["train", "all"] = _f("train", "which split of each mix source trains: its training split "
                                            "(the same split settings as --dataset) or all of it, for a folder "
                                            "that holds nothing else (a fold of development images)")
    model: str = _f("grconvnet", "network of the zoo (qfaap.models.list_models())")
    modality: Literal["rgb", "depth", "rgbd"] = _f("rgb", "network input")
    depth_kind: Literal["distance", "height"] = _f("distance", "what the depth channel holds: the stored depth "
                                                   "minus its mean (the reference's) or the height above the "
                                                   "table fitted to each crop's depth (qfaap.models.depth)")
    input_size: int | None = _f(None, "crop side in pixels (default: 300 for ggcnn/ggcnn2, 224 otherwise)")
    channel_size: int | None = _f(None, "base width of the configurable CNNs (default 32)")
    dropout: float | None = _f(None, "per-head dropout probability (grconvnet, fcgnet, se_resunet)")
    loss: LossKind = _f("smooth_l1", "smooth_l1 (paper, all models) or mse (the reference's TF-Grasp)")
    epochs: int = _f(50, "number of epochs")
    batch_size: int = _f(8, "batch size per process")
    batches_per_epoch: int | None = _f(None, "optimiser steps per epoch (default: one pass over the training split)")
    lr: float = _f(1e-3, "Adam learning rate (of the first epochs when lr_milestones is set)")
    lr_milestones: list[int] = setting([], "epochs after which lr ×= lr_gamma (none: a fixed lr, as the paper)")
    lr_gamma: float = _f(0.1, "lr decay factor at each of lr_milestones")
    weight_decay: float = _f(0.0, "Adam weight decay")
    augment: bool | None = _f(None, "random zoom and rotation (default: on, off for jacquard)")
    rotation: Literal["quarter", "any"] = _f("quarter", "training rotations: multiples of 90 degrees, or any angle "
                                             "about the crop centre")
    split_mode: SplitMode = _f(DEFAULT_SPLIT["split_mode"], "held-out split: image-wise, object-wise, official")
    split_ratio: float = _f(DEFAULT_SPLIT["split_ratio"], "training fraction of the split")
    split_seed: int = _f(DEFAULT_SPLIT["split_seed"], "seed of the split shuffle (123 as the reference)")
    seed: int = _f(0, "seed of weights, sampling order and augmentation")
    num_workers: int = num_workers_field(2, "data-loading worker processes")
    device: str = device_field()
    channels_last: bool = channels_last_field("channels_last memory format for the CNNs")
    precision: str = precision_field()
    compile: bool = compile_field()
    checkpoint_every: int = _f(100, "write last.pt every N optimiser steps (0: at epoch ends only)")
    eval_batch_size: int | None = _f(None, "batch size of the O-ACC pass (default: batch_size)")
    max_eval_samples: int | None = _f(None, "score at most N held-out images per epoch (default: all)")
    init: str | None = _f(None, "start from this checkpoint's weights (fine-tuning): the same model, modality and "
                                "input size; the optimiser starts fresh")
    progress: bool = _f(True, "show a progress bar")
    out: str | None = _f(None, "run folder (default: runs/train/<model>_<dataset>-<time>)")


@dataclass(frozen=True)
class MixSource:
    """One ``mix`` entry: ``repeat`` copies of the training split of ``dataset`` at ``root`` join each pass,
    each item a ``grid`` x ``grid`` mosaic of its images when ``grid`` > 1 (:mod:`qfaap.training.mosaic`)."""

    spec: str
    dataset: str
    root: str
    repeat: int = 1
    grid: int = 1

    def key(self) -> tuple[str, str, int, int]:
        """What a resume compares: ``cornell:data/c/`` and ``cornell:data/c:1`` are the same source."""
        return self.dataset, PurePath(self.root).as_posix(), self.repeat, self.grid


#: a last ':'-field that reads as a number was meant as REPEAT (so ``:1.5`` is an error, not part of the root)
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
#: a last ':'-field such as ``3x3`` is a mosaic grid
_GRID = re.compile(r"(\d+)[xX](\d+)")


def parse_mix_spec(spec: str) -> MixSource:
    """``DATASET:ROOT[:REPEAT][:GxG]`` -> :class:`MixSource`; a bad spec is a one-line ConfigError.

    DATASET is the text before the first ':' (no dataset name holds one); a last
    ':'-field ``GxG`` is the mosaic grid, then REPEAT is the last ':'-field when it
    is a number, so a ROOT may hold ':' (write ``:1`` after a ROOT that itself
    ends in ``:<number>``).
    """
    known = get_args(DatasetName)
    dataset, sep, rest = str(spec).partition(":")
    if not sep:
        raise ConfigError(f"mix spec {spec!r}: expected DATASET:ROOT[:REPEAT][:GxG]")
    if dataset not in known:
        raise ConfigError(f"mix spec {spec!r}: unknown dataset {dataset!r}; known: {', '.join(known)}")
    grid = 1
    head, sep, tail = rest.rpartition(":")
    if sep and (match := _GRID.fullmatch(tail)):
        if match[1] != match[2] or int(match[1]) < 2:
            raise ConfigError(f"mix spec {spec!r}: a mosaic grid is square and at least 2x2, got {tail!r}")
        rest, grid = head, int(match[1])
    root, repeat = rest, 1
    head, sep, tail = rest.rpartition(":")
    if sep and _NUMBER.fullmatch(tail):
        if not re.fullmatch(r"[+-]?\d+", tail) or int(tail) < 1:
            raise ConfigError(f"mix spec {spec!r}: REPEAT must be a positive integer, got {tail!r}")
        root, repeat = head, int(tail)
    if not root:
        raise ConfigError(f"mix spec {spec!r}: no ROOT folder")
    return MixSource(str(spec), dataset, root, repeat, grid)


def mix_sources(cfg: TrainConfig) -> list[MixSource]:
    """The parsed ``cfg.mix`` entries, in order."""
    return [parse_mix_spec(spec) for spec in cfg.mix]


def epoch_lr(cfg: TrainConfig, epoch: int) -> float:
    """The learning rate of 0-based ``epoch``: ``lr`` times ``lr_gamma`` per milestone already passed
    (milestone m lowers it from the (m+1)-th epoch on, as ``MultiStepLR`` stepped once per epoch)."""
    return cfg.lr * cfg.lr_gamma ** sum(1 for m in cfg.lr_milestones if epoch >= m)


def resolved_augment(cfg: TrainConfig) -> bool:
    """The paper augments every dataset but Jacquard."""
    return cfg.dataset != "jacquard" if cfg.augment is None else cfg.augment


def validate_config(cfg: TrainConfig) -> None:
    from ..models import is_model, list_models

    if not is_model(cfg.model):
        raise ConfigError(f"unknown model {cfg.model!r}; known models: {', '.join(list_models())}")
    if cfg.root is None:
        raise ConfigError("no dataset root: set root in the config or pass --root PATH")
    for name in ("epochs", "batch_size"):
        if getattr(cfg, name) < 1:
            raise ConfigError(f"{name} must be at least 1, got {getattr(cfg, name)}")
    for name in ("batches_per_epoch", "eval_batch_size", "max_eval_samples"):
        value = getattr(cfg, name)
        if value is not None and value < 1:
            raise ConfigError(f"{name} must be at least 1 when set, got {value}")
    if cfg.num_workers < 0 or cfg.checkpoint_every < 0:
        raise ConfigError("num_workers and checkpoint_every must not be negative")
    if not cfg.lr > 0:
        raise ConfigError(f"lr must be positive, got {cfg.lr}")
    if not 0 < cfg.lr_gamma <= 1:
        raise ConfigError(f"lr_gamma must be in (0, 1], got {cfg.lr_gamma}")
    if any(m < 1 for m in cfg.lr_milestones) or list(cfg.lr_milestones) != sorted(set(cfg.lr_milestones)):
        raise ConfigError(f"lr_milestones must be increasing epoch numbers >= 1, got {list(cfg.lr_milestones)}")
    if cfg.depth_kind != "distance" and cfg.modality == "rgb":
        raise ConfigError(f"depth_kind {cfg.depth_kind!r} needs a modality that reads depth (depth or rgbd), "
                          "not rgb")
    mix_sources(cfg)  # the spelling of each spec now; its root folder is checked when the data is built
    check_precision(cfg.precision)
