"""Train / held-out splits: image-wise (seeded shuffle), object-wise, or a dataset's official files."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..errors import ConfigError

SPLITS = ("train", "val", "all")
SPLIT_MODES = ("image", "object", "official")


def image_wise(n: int, split: str, *, ratio: float = 0.9, seed: int = 123) -> list[int]:
    """Seeded shuffle, then the first ``ratio`` for training and the rest held out.

    Uses NumPy's legacy ``RandomState(seed).shuffle`` on ``range(n)``, the same
    draw as the GR-ConvNet / QFAAP scripts (``np.random.seed(123)``), so the
    default split selects the same images as theirs for the same file order.
    """
    _check(split, ratio)
    order = list(range(n))
    np.random.RandomState(seed).shuffle(order)
    cut = int(np.floor(ratio * n))
    return sorted(_pick(order, cut, split))


def object_wise(groups: Sequence[str], split: str, *, ratio: float = 0.9, seed: int = 123) -> list[int]:
    """Hold out whole objects: the unique ``groups`` keys are shuffled with ``seed`` and split."""
    _check(split, ratio)
    keys = sorted(set(groups))
    np.random.RandomState(seed).shuffle(keys)
    cut = int(np.floor(ratio * len(keys)))
    chosen = set(_pick(keys, cut, split))
    return [i for i, g in enumerate(groups) if g in chosen]


def sorted_tail(n: int, split: str, *, ratio: float = 0.9) -> list[int]:
    """First ``ratio`` of the sorted list for training, the tail held out.

    Cornell has no object ids; consecutive ids are views of one object, so
    this is what the GR-ConvNet maintainers call its object-wise split.
    """
    _check(split, ratio)
    cut = int(np.floor(ratio * n))
    return list(_pick(list(range(n)), cut, split))


def _pick(order: list, cut: int, split: str) -> list:
    if split == "train":
        return order[:cut]
    if split == "val":
        return order[cut:]
    return order


def _check(split: str, ratio: float) -> None:
    if split not in SPLITS:
        raise ConfigError(f"unknown split {split!r}; use one of {', '.join(SPLITS)}")
    if not 0.0 < ratio < 1.0:
        raise ConfigError(f"split ratio must be between 0 and 1, got {ratio}")
