"""One pipeline for every grasp dataset: raw sample -> network input and label maps.

A dataset subclass only finds its samples on disk and reads one raw sample
(RGB, depth in metres, rectangles in image pixels). :class:`GraspDataset`
does the rest, identically for all of them: split selection, square crop,
zoom (training only), resize to the input size, rotation by multiples of 90
degrees (training only), label maps, tensors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Sequence

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import ConfigError, DatasetError
from ..grasp import crop_resize_rects, draw_label_maps, rects_to_corners, rotate_rects
from . import splits
from .io import inpaint_depth, read_depth

MODALITIES = ("rgb", "depth", "rgbd")
#: training rotations: multiples of 90 degrees (exact, no resampling) or any angle (resampled about the crop centre)
ROTATIONS = ("quarter", "any")


@dataclass
class RawSample:
    """A sample as stored: RGB uint8 ``H x W x 3``, depth float32 metres or None, rects ``(N, 5)`` pixels."""

    rgb: np.ndarray
    depth: np.ndarray | None
    rects: np.ndarray
    id: str


def check_root(root: str | Path, dataset: str) -> Path:
    root = Path(root).expanduser()
    if not root.exists():
        raise DatasetError(f"{dataset} root not found: {root}")
    if not root.is_dir():
        raise DatasetError(f"{dataset} root is not a folder: {root}")
    return root


class GraspDataset(Dataset):
    """Base class of the Cornell, Jacquard and OCID loaders (and of user datasets).

    Subclasses set ``name``, ``crop`` (``"gt-center"``: a square of
    ``crop_size`` px centred on the mean ground-truth vertex, as GG-CNN crops
    Cornell; ``"center"``: the largest centred square) and implement
    :meth:`find_entries` and :meth:`load_raw`; optionally :meth:`object_groups`
    and :meth:`official_split`.

    Items are dicts: ``rgb`` (3 x S x S float in [0, 1]), ``depth`` (1 x S x S
    metres; zeros when the modality has no depth and the files have none),
    ``target`` (4 x S x S label maps), ``rects`` ((N, 5) float32 in network
    pixels) and ``id``.
    """

    name: ClassVar[str] = "dataset"
    crop: ClassVar[str] = "center"
    layout_hint: ClassVar[str] = ""

    def __init__(self, root: str | Path, *, split: str = "train", modality: str = "rgbd",
                 input_size: int = 224, augment: bool | None = None, split_mode: str = "image",
                 split_ratio: float = 0.9, seed: int = 123, crop_size: int | None = None,
                 zoom_range: tuple[float, float] = (0.5, 1.0), rotation: str = "quarter"):
        if modality not in MODALITIES:
            raise ConfigError(f"unknown modality {modality!r}; use one of {', '.join(MODALITIES)}")
        if split_mode not in splits.SPLIT_MODES:
            raise ConfigError(f"unknown split mode {split_mode!r}; use one of {', '.join(splits.SPLIT_MODES)}")
        if rotation not in ROTATIONS:
            raise ConfigError(f"unknown rotation {rotation!r}; use one of {', '.join(ROTATIONS)}")
        if input_size < 8:
            raise ConfigError(f"input size must be at least 8 px, got {input_size}")
        if not 0 < zoom_range[0] <= zoom_range[1] <= 1:
            raise ConfigError(f"zoom range must lie in (0, 1], got {zoom_range}")
        self.root = check_root(root, self.name)
        self.split, self.modality, self.input_size = split, modality, int(input_size)
        self.augment = (split == "train") if augment is None else bool(augment)
        self.crop_size = int(crop_size or input_size)
        self.zoom_range = zoom_range
        self.rotation = rotation
        entries = self.find_entries(self.root)
        if not entries:
            raise DatasetError(f"no {self.name} samples found under {self.root}{self.layout_hint}")
        self.all_entries = entries
        if split_mode == "official":
            self.entries = self.official_split(split)
        else:
            if split_mode == "image":
                idx = splits.image_wise(len(entries), split, ratio=split_ratio, seed=seed)
            else:
                groups = self.object_groups(entries)
                idx = (splits.sorted_tail(len(entries), split, ratio=split_ratio) if groups is None
                       else splits.object_wise(groups, split, ratio=split_ratio, seed=seed))
            self.entries = [entries[i] for i in idx]
        if not self.entries:
            raise DatasetError(f"the {split!r} split of {self.root} is empty ({len(entries)} samples in all)")

    # ---- what a subclass provides ---------------------------------------------------------

    def find_entries(self, root: Path) -> list[Any]:
        """All samples under ``root``, in a deterministic (sorted) order."""
        raise NotImplementedError

    def load_raw(self, entry: Any, *, need_depth: bool) -> RawSample:
        """Read one sample; depth may be None when ``need_depth`` is False and it is absent."""
        raise NotImplementedError

    def object_groups(self, entries: Sequence[Any]) -> list[str] | None:
        """One object key per entry for object-wise splits; None means 'sorted order'."""
        return None

    def official_split(self, split: str) -> list[Any]:
        raise ConfigError(f"{self.name} has no official split files; use split_mode image or object")

    def load_depth(self, path: Path | None, rgb: np.ndarray, *, need_depth: bool, scale: float = 1.0,
                   missing_hint: str = "") -> np.ndarray | None:
        """Depth in metres with holes inpainted; None when absent and not needed."""
        if path is None or not path.exists():
            if need_depth:
                raise DatasetError(f"depth image not found: {path}{missing_hint}")
            return None
        depth = inpaint_depth(read_depth(path, scale=scale))
        if depth.shape != rgb.shape[:2]:
            raise DatasetError(f"depth {path} is {depth.shape[1]}x{depth.shape[0]} but its RGB image is "
                               f"{rgb.shape[1]}x{rgb.shape[0]}")
        return depth

    # ---- the shared pipeline ------------------------------------------------------------------

    @property
    def needs_depth(self) -> bool:
        return self.modality in ("depth", "rgbd")

    def __len__(self) -> int:
        return len(self.entries)

    def raw(self, index: int) -> RawSample:
        return self.load_raw(self.entries[index], need_depth=self.needs_depth)

    def __getitem__(self, index: int) -> dict[str, Any]:
        raw = self.raw(index)
        if self.augment:
            # torch's RNG: DataLoader seeds each worker from its generator, so runs reproduce and resume.
            zoom = float(torch.empty(()).uniform_(*self.zoom_range)) if self.zoom_range[0] < 1 else 1.0
            k = int(torch.randint(0, 4, ()))
            angle = float(torch.empty(()).uniform_(0.0, 2 * math.pi)) if self.rotation == "any" else 0.0
        else:
            zoom, k, angle = 1.0, 0, 0.0
        if angle:
            return self.prepare(raw, zoom=zoom, angle=angle)
        return self.prepare(raw, zoom=zoom, rotations=k)

    def crop_box(self, raw: RawSample) -> tuple[int, int, int]:
        """``(left, top, side)`` of the square that becomes the network input before zoom."""
        h, w = raw.rgb.shape[:2]
        if self.crop == "gt-center" and len(raw.rects):
            side = min(self.crop_size, h, w)
            centre = rects_to_corners(raw.rects).reshape(-1, 2).mean(axis=0).astype(int)
        else:
            side = min(h, w)
            centre = np.array([w // 2, h // 2])
        left = int(np.clip(centre[0] - side // 2, 0, w - side))
        top = int(np.clip(centre[1] - side // 2, 0, h - side))
        return left, top, side

    def prepare(self, raw: RawSample, *, zoom: float = 1.0, rotations: int = 0, angle: float = 0.0
                ) -> dict[str, Any]:
        """Crop, zoom, resize and rotate one raw sample into network input and label maps.

        ``angle`` (radians, counter-clockwise on screen) turns the whole image about the crop's centre before
        the crop, so the crop holds real pixels wherever the image reaches (edges are repeated beyond it).
        """
        s = self.input_size
        left, top, side = self.crop_box(raw)
        if angle:
            raw = rotate_raw(raw, angle, (left + (side - 1) / 2, top + (side - 1) / 2))
        zside = max(int(round(side * zoom)), 1)
        left += (side - zside) // 2
        top += (side - zside) // 2
        k = s / zside
        rgb = _resize(raw.rgb[top:top + zside, left:left + zside], s)
        if raw.depth is not None:
            depth = _resize(raw.depth[top:top + zside, left:left + zside], s)
        else:
            if self.needs_depth:
                raise DatasetError(f"sample {raw.id} has no depth but modality is {self.modality}")
            depth = np.zeros((s, s), np.float32)
        rects = crop_resize_rects(raw.rects, left, top, k)
        if rotations % 4:
            rgb = np.rot90(rgb, rotations)
            depth = np.rot90(depth, rotations)
            rects = rotate_rects(rects, rotations * math.pi / 2, ((s - 1) / 2, (s - 1) / 2))
        target = draw_label_maps(rects, (s, s), width_scale=s / 2)
        return {
            "rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))).float().div_(255.0),
            "depth": torch.from_numpy(np.ascontiguousarray(depth))[None].float(),
            "target": torch.from_numpy(target),
            "rects": torch.from_numpy(rects.astype(np.float32)),
            "id": raw.id,
        }


def rotate_raw(raw: RawSample, angle: float, center: tuple[float, float]) -> RawSample:
    """``raw`` turned by ``angle`` (radians, counter-clockwise on screen) about ``center`` (x, y), same size."""
    h, w = raw.rgb.shape[:2]
    turn = cv2.getRotationMatrix2D(center, math.degrees(angle), 1.0)

    def warp(img: np.ndarray) -> np.ndarray:
        return cv2.warpAffine(img, turn, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    depth = None if raw.depth is None else warp(raw.depth)
    return RawSample(warp(raw.rgb), depth, rotate_rects(raw.rects, angle, center), raw.id)


def _resize(img: np.ndarray, size: int) -> np.ndarray:
    if img.shape[0] == size and img.shape[1] == size:
        return np.ascontiguousarray(img)
    interp = cv2.INTER_AREA if img.shape[0] > size else cv2.INTER_LINEAR
    return cv2.resize(img, (size, size), interpolation=interp)


def collate_grasp_batch(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack tensors; keep the variable-length ``rects`` and the ``id`` as lists."""
    if not items:
        raise ValueError("cannot collate an empty batch")
    return {
        "rgb": torch.stack([it["rgb"] for it in items]),
        "depth": torch.stack([it["depth"] for it in items]),
        "target": torch.stack([it["target"] for it in items]),
        "rects": [it["rects"] for it in items],
        "id": [it["id"] for it in items],
    }
