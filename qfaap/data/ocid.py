"""OCID_grasp: ``<seq>/rgb/<name>.png``, ``<seq>/depth/<name>.png`` (uint16 mm), ``<seq>/Annotations/<stem>.txt``.

The official split files ``data_split/training_0.txt`` and
``validation_0.txt`` list ``<seq>,<name>.png`` lines; the validation file is
the test set of the published numbers. ``write_ocid_sample`` and
``write_ocid_split`` write the same layout (the simulator's clutter scenes).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DatasetError
from ..fileio import atomic_imwrite, atomic_write_text
from ..grasp import rects_to_corners
from .base import GraspDataset, RawSample
from .io import read_corner_rects, read_rgb, write_corner_rects

OFFICIAL = {"train": ["training_0"], "val": ["validation_0"], "all": ["training_0", "validation_0"]}


@dataclass(frozen=True)
class OcidEntry:
    seq: str
    name: str
    root: Path

    @property
    def stem(self) -> str:
        return self.name[:-4] if self.name.endswith(".png") else self.name

    def path(self, kind: str) -> Path:
        base = self.root / self.seq
        if kind == "grasps":
            return base / "Annotations" / f"{self.stem}.txt"
        return base / kind / self.name


class OcidDataset(GraspDataset):
    name = "ocid"
    crop = "center"
    layout_hint = " (expected <seq>/Annotations/<stem>.txt beside <seq>/rgb/<stem>.png)"

    def find_entries(self, root: Path) -> list[OcidEntry]:
        entries = []
        for ann in sorted(root.rglob("Annotations/*.txt")):
            seq = ann.parent.parent
            entries.append(OcidEntry(seq.relative_to(root).as_posix(), f"{ann.stem}.png", root))
        return entries

    def official_split(self, split: str) -> list[OcidEntry]:
        entries = []
        for fname in OFFICIAL[split]:
            path = self.root / "data_split" / f"{fname}.txt"
            if not path.is_file():
                raise DatasetError(f"OCID split file not found: {path}")
            try:
                text = path.read_text(encoding="utf-8")
            except UnicodeDecodeError as exc:
                raise DatasetError(f"OCID split file is not text (byte {exc.start}): {path}") from None
            for n, line in enumerate(text.splitlines(), 1):
                line = line.strip()
                if not line:
                    continue
                seq, sep, name = line.partition(",")
                if not sep or not name.strip():
                    raise DatasetError(f"{path}:{n}: expected '<sequence>,<file>.png', got {line!r}")
                entries.append(OcidEntry(seq.strip(), name.strip(), self.root))
        return entries

    def object_groups(self, entries):
        # A sequence is one arrangement of objects seen from several frames: hold sequences out together.
        return [e.seq for e in entries]

    def load_raw(self, entry: OcidEntry, *, need_depth: bool) -> RawSample:
        rgb = read_rgb(entry.path("rgb"))
        depth = self.load_depth(entry.path("depth"), rgb, need_depth=need_depth, scale=1e-3)
        return RawSample(rgb, depth, read_corner_rects(entry.path("grasps")), f"{entry.seq}/{entry.stem}")


def write_ocid_sample(root: str | Path, seq: str, name: str, rgb: np.ndarray, depth: np.ndarray | None,
                      rects: np.ndarray, semantic_mask: np.ndarray | None = None,
                      instance_mask: np.ndarray | None = None) -> OcidEntry:
    """Write one frame in the OCID_grasp layout; the annotation file comes last (it marks completion)."""
    if not name.endswith(".png"):
        name = f"{name}.png"
    entry = OcidEntry(seq, name, Path(root))
    atomic_imwrite(entry.path("rgb"), np.asarray(rgb, np.uint8))
    if depth is not None:
        mm = np.clip(np.nan_to_num(np.asarray(depth) * 1000.0), 0, 65535).round().astype(np.uint16)
        atomic_imwrite(entry.path("depth"), mm, rgb=False)
    if semantic_mask is not None:
        atomic_imwrite(entry.path("seg_mask_labeled_combi"), np.asarray(semantic_mask, np.uint8), rgb=False)
    if instance_mask is not None:
        atomic_imwrite(entry.path("seg_mask_instances_combi"), np.asarray(instance_mask, np.uint16), rgb=False)
    atomic_write_text(entry.path("grasps"), write_corner_rects(rects_to_corners(rects)))
    return entry


def write_ocid_split(root: str | Path, split_name: str, entries: list[tuple[str, str]]) -> Path:
    """Write ``data_split/<split_name>.txt`` with one ``<seq>,<file>.png`` line per entry."""
    lines = [f"{seq},{name if name.endswith('.png') else name + '.png'}" for seq, name in entries]
    return atomic_write_text(Path(root) / "data_split" / f"{split_name}.txt", "\n".join(lines) + "\n")
