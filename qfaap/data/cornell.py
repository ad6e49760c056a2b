"""Cornell Grasping Dataset: ``pcdXXXXr.png``, ``pcdXXXXd.tiff``, ``pcdXXXXcpos.txt``.

Files are found by recursive search and keyed by their 4-digit id, so the
original ``01 … 10`` folders, the Kaggle mirror's extra ``archive/`` level and
re-packaged layouts (``image/``, ``pos_label/`` …) all load. The depth TIFFs
are not part of the download: ``qfaap prepare-cornell ROOT`` writes them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DatasetError
from ..fileio import atomic_imwrite, atomic_write_text
from ..grasp import rects_to_corners
from .base import GraspDataset, RawSample
from .io import read_corner_rects, read_rgb, write_corner_rects

_ID = re.compile(r"^pcd(\d{4})(cpos\.txt|r\.png|d\.tiff)$")


@dataclass(frozen=True)
class CornellEntry:
    id: str
    grasps: Path
    rgb: Path
    depth: Path | None


def find_cornell_files(root: Path) -> dict[str, dict[str, Path]]:
    """``{id: {"cpos.txt": path, "r.png": path, "d.tiff": path}}`` found anywhere under ``root``."""
    found: dict[str, dict[str, Path]] = {}
    for path in sorted(root.rglob("pcd*")):
        m = _ID.match(path.name)
        if m and path.is_file():
            found.setdefault(m.group(1), {}).setdefault(m.group(2), path)
    return found


class CornellDataset(GraspDataset):
    name = "cornell"
    crop = "gt-center"
    layout_hint = " (expected pcdXXXXcpos.txt with pcdXXXXr.png beside, e.g. ROOT/01/pcd0100cpos.txt)"

    def find_entries(self, root: Path) -> list[CornellEntry]:
        entries = []
        for sid, files in sorted(find_cornell_files(root).items()):
            if "cpos.txt" not in files:
                continue
            if "r.png" not in files:
                raise DatasetError(f"Cornell sample {sid}: {files['cpos.txt']} has no pcd{sid}r.png beside it")
            entries.append(CornellEntry(sid, files["cpos.txt"], files["r.png"], files.get("d.tiff")))
        return entries

    def load_raw(self, entry: CornellEntry, *, need_depth: bool) -> RawSample:
        rgb = read_rgb(entry.rgb)
        depth = self.load_depth(entry.depth or entry.rgb.with_name(f"pcd{entry.id}d.tiff"), rgb,
                                need_depth=need_depth,
                                missing_hint=f"; run `qfaap prepare-cornell {self.root}` first")
        return RawSample(rgb, depth, read_corner_rects(entry.grasps), f"pcd{entry.id}")


def cornell_paths(root: str | Path, sample_id: int) -> dict[str, Path]:
    """Where sample ``sample_id`` lives in the original layout: ``ROOT/NN/pcdNNXX*``."""
    if not 0 <= sample_id <= 9999:
        raise DatasetError(f"Cornell sample ids have 4 digits; got {sample_id}")
    folder = Path(root) / f"{sample_id // 100:02d}"
    stem = f"pcd{sample_id:04d}"
    return {"rgb": folder / f"{stem}r.png", "depth": folder / f"{stem}d.tiff",
            "grasps": folder / f"{stem}cpos.txt"}


def write_cornell_sample(root: str | Path, sample_id: int, rgb: np.ndarray, depth: np.ndarray | None,
                         rects: np.ndarray) -> dict[str, Path]:
    """Write one sample in the Cornell layout (RGB PNG, float32-metre depth TIFF, cpos rectangles).

    The rectangle file is written last, so a sample is only discovered once
    all its files are complete.
    """
    paths = cornell_paths(root, sample_id)
    atomic_imwrite(paths["rgb"], np.asarray(rgb, np.uint8))
    if depth is not None:
        atomic_imwrite(paths["depth"], np.asarray(depth, np.float32), rgb=False)
    atomic_write_text(paths["grasps"], write_corner_rects(rects_to_corners(rects)))
    return paths
