"""Jacquard: ``<view>_<hash>_{RGB.png, perfect_depth.tiff, stereo_depth.tiff, grasps.txt}``.

Files are found by recursive search, so ``Jacquard_Dataset_N/<hash>/`` and
``Jacquard_Samples/Samples/<hash>/`` both load. Depth TIFFs are LZW float32,
read with OpenCV; the stereo depth's -1 holes are inpainted.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from ..errors import ConfigError
from .base import GraspDataset, RawSample
from .io import read_jacquard_rects, read_rgb

SUFFIX = "_grasps.txt"
DEPTH_KINDS = ("perfect", "stereo")


@dataclass(frozen=True)
class JacquardEntry:
    stem: str
    folder: Path

    def path(self, suffix: str) -> Path:
        return self.folder / f"{self.stem}{suffix}"

    @property
    def object_key(self) -> str:
        return self.stem.split("_", 1)[-1]


class JacquardDataset(GraspDataset):
    name = "jacquard"
    crop = "center"
    layout_hint = " (expected <view>_<hash>_grasps.txt beside <view>_<hash>_RGB.png)"

    def __init__(self, root, *, depth_kind: str = "perfect", **kw):
        if depth_kind not in DEPTH_KINDS:
            raise ConfigError(f"unknown Jacquard depth {depth_kind!r}; use perfect or stereo")
        self.depth_kind = depth_kind
        super().__init__(root, **kw)

    def find_entries(self, root: Path) -> list[JacquardEntry]:
        return [JacquardEntry(p.name[: -len(SUFFIX)], p.parent)
                for p in sorted(root.rglob(f"*{SUFFIX}")) if p.is_file()]

    def object_groups(self, entries: Sequence[JacquardEntry]) -> list[str]:
        return [e.object_key for e in entries]

    def load_raw(self, entry: JacquardEntry, *, need_depth: bool) -> RawSample:
        rgb = read_rgb(entry.path("_RGB.png"))
        depth = self.load_depth(entry.path(f"_{self.depth_kind}_depth.tiff"), rgb, need_depth=need_depth)
        return RawSample(rgb, depth, read_jacquard_rects(entry.path(SUFFIX)), entry.stem)
