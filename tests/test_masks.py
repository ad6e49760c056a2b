"""Procedural hand silhouettes: shape, touching the box, determinism, batch rendering."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from qfaap.attack.masks import (Approaches, hand_masks, place_patch, rect_approaches, rect_boxes, render_hand_masks,
                                sample_hand_params)
from qfaap.errors import AttackError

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
    params = sample_hand_params(10, max_gap_px=0.0, generator=g)._replace(gap=torch.full((10,), 6.0))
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


def test_rect_approaches_jaw_ends_and_hands_beside_the_rectangle():
    rects = [torch.tensor([[10.0, 10.0, 0.0, 4.0, 2.0], [48.0, 48.0, math.pi / 2 - 1e-7, 20.0, 8.0]]),
             torch.zeros(0, 5)]
    ap = rect_approaches(rects, torch.tensor([0.99, 0.3]))
    # the second rectangle of image 0: opening axis vertical on screen, jaws 10 px above and below
    assert torch.allclose(ap.points[0], torch.tensor([[48.0, 38.0], [48.0, 58.0]]), atol=1e-4)
    assert torch.allclose(ap.normals[0], torch.tensor([[0.0, -1.0], [0.0, 1.0]]), atol=1e-6)
    assert bool(torch.isnan(ap.points[1]).all())
    # rendered: touching a jaw end, never inside the rectangle
    n = 12
    g = torch.Generator().manual_seed(4)
    params = sample_hand_params(n, generator=g)
    tiled = Approaches(ap.points[:1].expand(n, 2, 2), ap.normals[:1].expand(n, 2, 2))
    masks = render_hand_masks(params, tiled, H, W)
    ys = torch.arange(H).view(H, 1) + 0.5
    xs = torch.arange(W).view(1, W) + 0.5
    inner = ((xs - 48).abs() <= 3) & ((ys - 48).abs() <= 9)  # the rectangle, one pixel in
    assert not bool((masks & inner).any())
    jaws = ((xs - 48).abs() <= 2) & (((ys - 38).abs() <= 2) | ((ys - 58).abs() <= 2))
    assert bool((masks & jaws).flatten(1).any(1).all())


def test_boxes_reaching_out_of_the_frame_still_get_a_visible_hand():
    n = 16
    boxes = torch.tensor([[-30.0, -20.0, 60.0, 110.0]]).repeat(n, 1)  # wider than the frame on three sides
    masks = hand_masks(n, H, W, boxes, generator=torch.Generator().manual_seed(2))
    assert bool(masks.flatten(1).any(1).all())


def test_place_patch_squares_and_hands():
    from qfaap.attack.masks import draw_placements
    from qfaap.attack.patch import paste_in_mask

    g = torch.Generator().manual_seed(5)
    images = torch.rand(4, 3, H, W, generator=g)
    patch = torch.rand(3, 32, 32, generator=g)
    rects = [torch.tensor([[48.0, 48.0, 0.3, 24.0, 8.0]])] * 4
    for kind in ("square", "hand"):
        rows = draw_placements(kind, 4, generator=g)
        patched, mask = place_patch(images, patch, rows, rects)
        assert bool(mask.flatten(1).any(1).all())
        out = ~mask.expand_as(images)
        assert torch.equal(patched[out], images[out])
    assert torch.equal(patched, paste_in_mask(images, patch, mask))
    with pytest.raises(AttackError):
        draw_placements("circle", 2)
