"""Grasp datasets on one shared pipeline: ``build_dataset("cornell" | "jacquard" | "ocid", root, ...)``."""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError
from .base import MODALITIES, GraspDataset, RawSample, collate_grasp_batch
from .cornell import CornellDataset, write_cornell_sample
from .jacquard import JacquardDataset
from .ocid import OcidDataset, write_ocid_sample, write_ocid_split

DATASETS: dict[str, type[GraspDataset]] = {
    "cornell": CornellDataset,
    "jacquard": JacquardDataset,
    "ocid": OcidDataset,
}


def list_datasets() -> list[str]:
    return sorted(DATASETS)


def build_dataset(name: str, root: str | Path, **kwargs) -> GraspDataset:
    """A dataset by name; ``kwargs`` go to :class:`GraspDataset` (split, modality, input_size, ...)."""
    try:
        cls = DATASETS[name]
    except KeyError:
        raise ConfigError(f"unknown dataset {name!r}; known: {', '.join(list_datasets())}") from None
    return cls(root, **kwargs)


__all__ = [
    "DATASETS", "MODALITIES", "GraspDataset", "RawSample", "build_dataset", "collate_grasp_batch",
    "list_datasets", "write_cornell_sample", "write_ocid_sample", "write_ocid_split",
]
