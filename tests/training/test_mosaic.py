"""Mosaic tiles (qfaap.training.mosaic): where each tile's pixels, labels and depth go."""

import numpy as np
import pytest
import torch

from qfaap.grasp import draw_label_maps
from qfaap.models.depth import table_height
from qfaap.training.mosaic import MosaicTiles, tile_items

S = 32


def _item(k: int, rects, depth=None) -> dict:
    rects = np.asarray(rects, np.float32).reshape(-1, 5)
    return {"rgb": torch.full((3, S, S), k / 10.0), "depth": torch.zeros(1, S, S) if depth is None else depth,
            "target": torch.from_numpy(draw_label_maps(rects, (S, S), width_scale=S / 2)),
            "rects": torch.from_numpy(rects), "id": f"img{k}"}


def test_each_item_lands_in_its_tile_with_its_rectangles_shrunk():
    centre = [15.5, 15.5, 0.3, 12.0, 6.0]
    out = tile_items([_item(k, [centre]) for k in range(4)], 2)
    assert out["rgb"].shape == (3, S, S) and out["depth"].shape == (1, S, S)
    for k, (y, x) in enumerate([(0, 0), (0, 16), (16, 0), (16, 16)]):
        assert torch.allclose(out["rgb"][:, y:y + 16, x:x + 16], torch.tensor(k / 10.0))
    # (15.5 + 0.5) / 2 - 0.5 = 7.5 in its tile; sizes halve, the angle stays
    want = np.array([[7.5 + x, 7.5 + y, 0.3, 6.0, 3.0] for y in (0, 16) for x in (0, 16)], np.float32)
    np.testing.assert_allclose(out["rects"].numpy(), want, atol=1e-5)
    np.testing.assert_allclose(out["target"].numpy(), draw_label_maps(want, (S, S), width_scale=S / 2), atol=1e-6)
    assert out["id"] == "mosaic(img0,img1,img2,img3)"


def test_a_rectangle_whose_centre_leaves_its_tile_is_dropped_and_leftover_pixels_carry_no_label():
    items = [_item(0, [[15.5, 15.5, 0.0, 24.0, 12.0], [-4.0, 10.0, 0.0, 24.0, 12.0]])] + [_item(k, []) for k in (1, 2)]
    out = tile_items(items + [_item(3, [])] * 6, 3)          # 32 // 3 = 10 px tiles, 1 px left at each edge
    assert len(out["rects"]) == 1
    assert (out["target"][:, 0] == 0).all() and (out["target"][:, :, 0] == 0).all()
    assert out["target"][0, 1:11, 1:11].sum() > 0 and out["target"][0, 11:].sum() == 0
    assert torch.allclose(out["rgb"][:, 0, 1:11], torch.tensor(0.0)) and torch.allclose(out["rgb"][:, 0, 11:21],
                                                                                          torch.tensor(0.1))


def _tilted_table(offset: float, box: bool) -> torch.Tensor:
    v, u = torch.meshgrid(torch.arange(S, dtype=torch.float32), torch.arange(S, dtype=torch.float32), indexing="ij")
    depth = offset + 0.004 * u + 0.002 * v                  # a tilted table, each tile at its own distance
    if box:
        depth[12:20, 12:20] -= 0.05
    return depth[None]


def test_every_tile_stands_on_one_flat_table_and_objects_keep_their_height():
    items = [_item(k, [], _tilted_table(0.6 + 0.2 * k, box=k % 2 == 0)) for k in range(4)]
    out = tile_items(items, 2)
    height = table_height(out["depth"][None])[0, 0]
    boxes = np.zeros((S, S), bool)
    for y, x in [(0, 0), (16, 0)]:                           # items 0 and 2 carry a box, each 4 x 4 px in its tile
        boxes[y + 7:y + 9, x + 7:x + 9] = True
    assert height[torch.from_numpy(boxes)].mean() == pytest.approx(0.05, abs=0.005)
    table = torch.ones(S, S, dtype=torch.bool)
    for y, x in [(0, 0), (16, 0)]:
        table[y + 5:y + 11, x + 5:x + 11] = False            # leave out the shrunk boxes' blurred edges
    assert height[table].abs().max() < 0.003


def test_a_depthless_source_is_tiled_as_it_is():
    out = tile_items([_item(k, []) for k in range(4)], 2)
    assert not out["depth"].any()


def test_the_mosaic_dataset_draws_its_partners_from_torch_and_keeps_the_length():
    class Base(torch.utils.data.Dataset):
        def __len__(self):
            return 5

        def __getitem__(self, i):
            return _item(i, [[15.5, 15.5, 0.0, 8.0, 4.0]])

    tiles = MosaicTiles(Base(), 2)
    assert len(tiles) == 5
    torch.manual_seed(3)
    first = tiles[4]["id"]
    torch.manual_seed(3)
    assert tiles[4]["id"] == first and first.startswith("mosaic(img4,")
    with pytest.raises(ValueError, match="at least 2"):
        MosaicTiles(Base(), 1)
