"""The training set of a run: the main dataset's training split, then each ``mix`` source's, repeated.

Every source goes through the same pipeline (modality, input size,
augmentation) and is split with the run's split settings, so a source's
held-out images never reach training. Only the main dataset's held-out split
is scored (:func:`qfaap.training.loop.evaluate`, ``best.pt``), so a model
selected on simulated scenes is not selected on the real images it trains on.
A source with a mosaic grid (``:3x3``) yields as many items, each tiled from
several of its images (:mod:`qfaap.training.mosaic`).
A repeated source is the same dataset object several times in a
``ConcatDataset``: its index range recurs, and the sampler, which draws from
``range(len(train_set))``, needs nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torch.utils.data import ConcatDataset, Dataset

from ..errors import ConfigError, QfaapError
from .config import MixSource, TrainConfig, mix_sources
from .mosaic import MosaicTiles


@dataclass(frozen=True)
class SourcePart:
    """What one source adds to each pass: its ``images`` training images, ``source.repeat`` times."""

    source: MixSource
    images: int

    @property
    def per_pass(self) -> int:
        return self.images * self.source.repeat


def build_train_set(cfg: TrainConfig, *, augment: bool, **common: Any) -> tuple[Dataset, list[SourcePart]]:
    """The run's training set and one :class:`SourcePart` per source (the main dataset first).

    ``common`` is what every source is built with (modality, input_size,
    split_mode, split_ratio, seed). Without ``mix`` the set is the main
    dataset itself, so such a run samples exactly as before mixing existed.
    """
    from ..data import build_dataset

    main = build_dataset(cfg.dataset, cfg.root, split="train", augment=augment, **common)
    parts = [SourcePart(MixSource(f"{cfg.dataset}:{cfg.root}", cfg.dataset, str(cfg.root)), len(main))]
    if not cfg.mix:
        return main, parts
    pieces: list[Dataset] = [main]
    for source in mix_sources(cfg):
        ds = _source_train_split(source, augment, common, split=cfg.mix_split)
        if source.grid > 1:
            ds = MosaicTiles(ds, source.grid)
        pieces += [ds] * source.repeat
        parts.append(SourcePart(source, len(ds)))
    return ConcatDataset(pieces), parts


def _source_train_split(source: MixSource, augment: bool, common: dict[str, Any], *, split: str = "train"
                        ) -> Dataset:
    """The training split (or all, ``split="all"``) of one mix source; its errors name the spec they come from."""
    from ..data import build_dataset

    if not Path(source.root).expanduser().is_dir():
        raise ConfigError(f"mix spec {source.spec!r}: root folder not found: {source.root}")
    try:
        return build_dataset(source.dataset, source.root, split=split, augment=augment, **common)
    except QfaapError as exc:  # same class (DatasetError, ConfigError), with the spec in front
        raise type(exc)(f"mix spec {source.spec!r}: {exc}") from None


def describe_parts(parts: list[SourcePart]) -> str:
    """The start-of-run line: training images per pass from each source (after repeats)."""
    def one(p: SourcePart) -> str:
        s = p.source
        count = f"{p.images} × {s.repeat} = {p.per_pass}" if s.repeat > 1 else f"{p.images}"
        tiles = f" ({s.grid}x{s.grid} mosaics)" if s.grid > 1 else ""
        return f"{s.dataset} {s.root}{tiles}: {count}"

    total = sum(p.per_pass for p in parts)
    main = parts[0].source
    return (f"training images per pass: {'; '.join(one(p) for p in parts)} ({total} in all); held-out "
            f"scoring on {main.dataset} {main.root} only")
