"""Procedural hand silhouettes: shape, touching the box, determinism, batch rendering."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from qfaap.aqp import AttackError
from qfaap.masks import hand_masks, rect_boxes, render_hand_masks, sample_hand_params

H = W = 96


def _box_mask(boxes: torch.Tensor) -> torch.Tensor:
    ys = torch.arange(H).view(1, H, 1) + 0.5
    xs = torch.arange(W).view(1, 1, W) + 0.5
    x0, y0, x1, y1 = (boxes[:, i].view(-1, 1, 1) for i in range(4))
    return ((xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)).unsqueeze(1)


def test_hands_touch_but_do_not_cover_the_box():
    g = torch.Generator().manual_seed(0)
    n = 40
    c = 20 + 56 * torch.rand(n, 2, generator=g)
    half = 6 + 8 * torch.rand(n, 2, generator=g)
    boxes = torch.cat([c - half, c + half], 1)
    masks = hand_masks(n, H, W, boxes, generator=g)
    assert masks.shape == (n, 1, H, W) and masks.dtype == torch.bool
    area = masks.float().mean(dim=(1, 2, 3))
    assert bool((area > 0.01).all()) and bool((area < 0.6).all())
    box = _box_mask(boxes)
    # the box interior (one pixel in from its edges) is never covered
    inner = -F.max_pool2d(-box.float(), 3, 1, 1) > 0.5
    assert not bool((masks & inner).any())
    # touching: the hand grown by 2 px reaches the box in every image
    grown = F.max_pool2d(masks.float(), 5, 1, 2) > 0.5
    assert bool((grown & box).flatten(1).any(1).all())


def test_gap_keeps_the_hand_away():
    g = torch.Generator().manual_seed(1)
    boxes = torch.tensor([[40.0, 40.0, 56.0, 56.0]]).repeat(10, 1)
    params = sample_hand_params(10, max_gap_px=0.0, generator=g)
    params = params._replace(gap=torch.full((10,), 6.0))
    masks = render_hand_masks(params, boxes, H, W)
    near = F.max_pool2d(_box_mask(boxes).float(), 9, 1, 4) > 0.5  # box grown by 4 px
    assert not bool((masks & near).any())


def test_reproducible_and_select():
    a = sample_hand_params(6, generator=torch.Generator().manual_seed(3))
    b = sample_hand_params(6, generator=torch.Generator().manual_seed(3))
    ma, mb = render_hand_masks(a, None, H, W), render_hand_masks(b, None, H, W)
    assert torch.equal(ma, mb)
    # rendering a subset of the table gives the same masks as rendering the whole table
    assert torch.equal(render_hand_masks(a.select(slice(2, 4)), None, H, W), ma[2:4])


def test_rect_boxes_axis_aligned_extent():
    rects = [
        torch.tensor([[50.0, 40.0, 0.0, 20.0, 10.0]]),           # opening along x
        torch.tensor([[30.0, 30.0, math.pi / 2 - 1e-9, 20.0, 10.0],
                      [60.0, 70.0, 0.0, 4.0, 2.0]]),              # opening along y, plus a second rect
        torch.zeros(0, 5),
    ]
    boxes = rect_boxes(rects)
    assert torch.allclose(boxes[0], torch.tensor([40.0, 35.0, 60.0, 45.0]), atol=1e-4)
    assert torch.allclose(boxes[1], torch.tensor([25.0, 20.0, 62.0, 71.0]), atol=1e-4)
    assert bool(torch.isnan(boxes[2]).all())
    # an image without rectangles still gets a hand
    masks = hand_masks(3, H, W, boxes, generator=torch.Generator().manual_seed(0))
    assert bool(masks.flatten(1).any(1).all())


def test_errors():
    with pytest.raises(AttackError):
        sample_hand_params(2, size_range=(0.0, 0.1))
    with pytest.raises(AttackError):
        render_hand_masks(sample_hand_params(2), torch.zeros(3, 4), H, W)


def test_rect_boxes_pick_one_rectangle_per_image():
    rects = [torch.tensor([[10.0, 10.0, 0.0, 4.0, 2.0], [80.0, 80.0, 0.0, 4.0, 2.0]]),
             torch.tensor([[50.0, 50.0, 0.0, 6.0, 2.0]]), torch.zeros(0, 5)]
    boxes = rect_boxes(rects, pick=torch.tensor([0.99, 0.0, 0.5]))
    assert torch.allclose(boxes[0], torch.tensor([78.0, 79.0, 82.0, 81.0]))  # the second rectangle
    assert torch.allclose(boxes[1], torch.tensor([47.0, 49.0, 53.0, 51.0]))
    assert bool(torch.isnan(boxes[2]).all())


def test_boxes_reaching_out_of_the_frame_still_get_a_visible_hand():
    n = 16
    boxes = torch.tensor([[-30.0, -20.0, 60.0, 110.0]]).repeat(n, 1)  # wider than the frame on three sides
    masks = hand_masks(n, H, W, boxes, generator=torch.Generator().manual_seed(2))
    assert bool(masks.flatten(1).any(1).all())
