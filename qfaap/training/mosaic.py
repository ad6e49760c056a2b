"""Mosaic tiles: GRID x GRID augmented crops of one source shrunk into a single training image.

A close real view teaches a network one object size: a Cornell crop shows its object 50-120 px across 224 px,
while a wide view with a person in it (the real-hand frames) shows a block 11-26 px across. Tiling shrinks the
close views to the wide view's scale and keeps every object labelled: no padding, no unlabelled copies.

Depth: every tile's table is fitted to its own depth (:func:`qfaap.models.depth.fit_table_surface`) and replaced
by one flat table at the tiles' mean table depth, so the network's own fit over the whole image finds one table
and each object keeps its height above it. A source without depth (zeros) is tiled as it is.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from ..grasp import crop_resize_rects, draw_label_maps, offset_rects
from ..models.depth import fit_table_surface


class MosaicTiles(Dataset):
    """Each item: ``base[index]`` and ``grid**2 - 1`` random others of ``base``, tiled ``grid`` x ``grid``."""

    def __init__(self, base: Dataset, grid: int):
        if grid < 2:
            raise ValueError(f"a mosaic needs a grid of at least 2, got {grid}")
        self.base, self.grid = base, int(grid)

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, index: int) -> dict[str, Any]:
        # torch's RNG, as the base dataset's augmentation: DataLoader seeds each worker, so runs reproduce
        others = torch.randint(0, len(self.base), (self.grid ** 2 - 1,)).tolist()
        return tile_items([self.base[index]] + [self.base[j] for j in others], self.grid)


def tile_items(items: list[dict[str, Any]], grid: int) -> dict[str, Any]:
    """``grid**2`` prepared items (rgb, depth, target, rects, id at one size S) -> one item of size S.

    Tiles are ``S // grid`` px, row-major from the top left; the few pixels left over at the edges repeat
    the edge pixels and carry no label. A rectangle keeps its tile: one whose centre leaves the tile is dropped.
    """
    if len(items) != grid ** 2:
        raise ValueError(f"a {grid} x {grid} mosaic takes {grid ** 2} items, got {len(items)}")
    size = items[0]["rgb"].shape[-1]
    tile = size // grid
    pad = (size - grid * tile) // 2
    rgb = np.zeros((grid * tile, grid * tile, 3), np.float32)
    depth = np.zeros((grid * tile, grid * tile), np.float32)
    target = np.zeros((4, size, size), np.float32)
    rects = []
    # the tables are fitted on the shrunk tiles: grid^2 times fewer pixels, the same surface
    shrunk = flat_table_depths([torch.from_numpy(_shrink(it["depth"][0].numpy(), tile))[None] for it in items])
    for (r, c), d in zip(((r, c) for r in range(grid) for c in range(grid)), shrunk):
        item = items[r * grid + c]
        y0, x0 = r * tile, c * tile
        rgb[y0:y0 + tile, x0:x0 + tile] = _shrink(item["rgb"].permute(1, 2, 0).numpy(), tile)
        depth[y0:y0 + tile, x0:x0 + tile] = d
        local = crop_resize_rects(item["rects"].numpy(), 0, 0, tile / size)
        local = local[(local[:, 0] >= -0.5) & (local[:, 0] < tile - 0.5)
                      & (local[:, 1] >= -0.5) & (local[:, 1] < tile - 0.5)]
        target[:, pad + y0:pad + y0 + tile, pad + x0:pad + x0 + tile] = draw_label_maps(
            local, (tile, tile), width_scale=size / 2)
        rects.append(offset_rects(local, pad + x0, pad + y0))
    edges = ((pad, size - grid * tile - pad),) * 2
    rgb = np.pad(rgb, edges + ((0, 0),), mode="edge")
    depth = np.pad(depth, edges, mode="edge")
    return {
        "rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))),
        "depth": torch.from_numpy(np.ascontiguousarray(depth))[None],
        "target": torch.from_numpy(target),
        "rects": torch.from_numpy(np.concatenate(rects).astype(np.float32)),
        "id": "mosaic(" + ",".join(str(it["id"]) for it in items) + ")",
    }


def flat_table_depths(depths: list[torch.Tensor]) -> list[np.ndarray]:
    """Each ``1 x H x W`` depth (metres) on one flat table: the mean table depth of all minus each pixel's height.

    Depths that are all zeros (an RGB-only run) come back unchanged.
    """
    depths = torch.stack(depths).float()                            # T x 1 x H x W
    if not bool(depths.any()):
        return [d[0].numpy() for d in depths]
    surface = fit_table_surface(depths)
    flat = surface.mean() - (surface - depths)
    return [d[0].numpy() for d in flat]


def _shrink(img: np.ndarray, side: int) -> np.ndarray:
    return cv2.resize(np.ascontiguousarray(img), (side, side), interpolation=cv2.INTER_AREA)
