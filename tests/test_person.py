"""The person segmenter's rules (qfaap.policy.person) on small synthetic RGB-D frames (a straight-down camera
over a dark table 0.8 m away, an arm reaching in from the top edge, blocks lying on the table) and on the
simulator's rendered hands."""

from __future__ import annotations

import numpy as np
import pytest

from qfaap.errors import ConfigError
from qfaap.policy.config import PolicyError
from qfaap.policy.person import (PersonSegmenter, colour_hint, colour_person, colour_reaching_in,
                                 make_frame_segmenter, person_colour, reaching_in, table_heights)
from qfaap.sim.camera import Intrinsics
from qfaap.sim.segment import SkinSegmenter

H, W = 96, 128
INTR = Intrinsics(W, H, 150.0, 150.0, (W - 1) / 2, (H - 1) / 2)   # ~5 mm per px on the table
TABLE = 0.8
TABLE_RGB = (40, 42, 45)
ARM = (slice(0, 60), slice(50, 70))          # from the top edge down to row 60
BLOCK = (slice(70, 80), slice(90, 100))       # a free block, inside the view


def scene(arm_rgb=(250, 250, 250), arm_height=0.06, arm_depth_holes: slice | None = None):
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[...] = TABLE_RGB
    depth = np.full((H, W), TABLE, np.float32)
    rgb[ARM], depth[ARM] = arm_rgb, TABLE - arm_height
    rgb[BLOCK], depth[BLOCK] = (30, 60, 200), TABLE - 0.03
    if arm_depth_holes is not None:
        depth[ARM[0], arm_depth_holes] = np.nan       # the over-exposed top of the arm: no depth
    return rgb, depth


def test_the_arm_reaching_in_is_the_person_the_block_is_not():
    rgb, depth = scene()
    m = PersonSegmenter()(rgb, depth, intrinsics=INTR)
    assert m[ARM].all() and not m[BLOCK].any()
    assert m.sum() < 1.3 * m[ARM].size            # little beyond the arm


def test_a_white_arm_without_depth_on_half_of_it_is_found_whole():
    rgb, depth = scene(arm_depth_holes=slice(50, 60))
    m = PersonSegmenter()(rgb, depth, intrinsics=INTR)
    assert m[ARM].all()
    # skin colour alone finds none of it (white is not skin)
    assert make_frame_segmenter("skin")(rgb)[ARM].mean() < 0.1


def test_a_held_block_goes_with_the_hand():
    rgb, depth = scene()
    rgb[60:66, 55:65], depth[60:66, 55:65] = (30, 60, 200), TABLE - 0.04     # held at the arm's end
    m = PersonSegmenter()(rgb, depth, intrinsics=INTR)
    assert m[60:66, 55:65].all() and not m[BLOCK].any()


def test_what_stands_inside_the_view_or_is_flat_is_no_person():
    height = table_heights(scene()[1], INTR)
    assert np.nanmax(np.abs(height[80:, :40])) < 1e-3
    flat = height.copy()
    flat[ARM] = 0.02                              # a sheet reaching in, lower than an arm's min_rise
    assert not reaching_in(flat)[ARM].any()
    inside = height.copy()
    inside[ARM] = 0.0
    inside[20:40, 50:70] = 0.06                   # an arm-high box that does not reach the edge
    assert not reaching_in(inside).any()


def test_a_hand_laid_flat_is_found_by_its_colour_a_table_of_skin_colour_is_not():
    rgb, depth = scene(arm_rgb=(205, 150, 125), arm_height=0.012)    # flatter than min_rise: depth misses it
    assert not reaching_in(table_heights(depth, INTR))[ARM].any()
    m = PersonSegmenter()(rgb, depth, intrinsics=INTR)
    assert m[ARM].all() and not m[BLOCK].any()
    # the same colour inside the view (a skin-coloured object on the table) is no person by colour
    inside = rgb.copy()
    inside[ARM] = TABLE_RGB
    inside[20:40, 50:70] = (205, 150, 125)
    assert not colour_reaching_in(inside).any()
    # a wooden table: skin colour everywhere reaches the edge, but covers more than a person in view does
    wood = np.empty_like(rgb)
    wood[...] = (200, 140, 110)
    assert SkinSegmenter().colour_mask(wood).mean() > 0.9
    assert not colour_reaching_in(wood).any()
    assert not PersonSegmenter()(wood, np.full((H, W), TABLE, np.float32), intrinsics=INTR).any()


def test_an_arm_on_a_table_of_skin_colour_does_not_grow_into_the_table():
    rgb, depth = scene(arm_rgb=(90, 55, 40))      # a dark arm that depth finds, on a pale pink table
    rgb[(rgb == TABLE_RGB).all(axis=2)] = (215, 205, 205)
    assert colour_hint(rgb)[80:].mean() > 0.9     # the table itself reads as the person's colour
    m = PersonSegmenter()(rgb, depth, intrinsics=INTR)
    assert m[ARM].all() and not m[BLOCK].any()
    assert m.sum() < 1.3 * m[ARM].size            # the growth keeps to the arm
    assert not person_colour(rgb)[80:].any()


def test_without_depth_colour_alone_and_errors():
    rgb, _ = scene(arm_rgb=(205, 150, 125))       # a skin-coloured arm
    m = PersonSegmenter()(rgb)                    # no depth: the RGB-only mode
    assert m[ARM].mean() > 0.9 and not m[BLOCK].any()
    assert (colour_person(rgb) == m).all()
    with pytest.raises(PolicyError, match="not the colour frame"):
        PersonSegmenter()(rgb, np.full((H // 2, W), TABLE, np.float32), intrinsics=INTR)
    blank = np.full((H, W), np.nan, np.float32)   # no valid depth at all: as without depth
    assert (PersonSegmenter()(rgb, blank, intrinsics=INTR) == m).all()
    few = blank.copy()
    few[0, :2] = TABLE                            # some depth, but no table in it
    with pytest.raises(PolicyError, match="person segmenter"):
        PersonSegmenter()(rgb, few, intrinsics=INTR)
    with pytest.raises(ConfigError, match="unknown hand segmenter"):
        make_frame_segmenter("sim")


def test_the_rendered_hand_is_found_whole_with_little_table():
    """The figures docs/sim-trials.md quotes (24 rendered hands, pair scenes, seed 0): a median 100 % of the hand
    (lowest 99.3 %), a median 176 table pixels (at most 416), the touched object taken with the hand."""
    from qfaap.sim.hand import place_hand
    from qfaap.sim.scene import STREAM_HAND, Scene, rng_for

    segmenter = PersonSegmenter()
    recall, table, objects = [], [], []
    with Scene(size=224) as sc:
        for idx in range(24):
            sc.build("pair", 0, idx)
            hand = place_hand(sc, sc.objects[0], rng_for(0, idx, STREAM_HAND))
            frame = sc.render()
            truth, on_object = hand.mask(frame), np.isin(frame.seg, [o.body for o in sc.objects])
            m = segmenter(frame.rgb, frame.depth, None, frame.intrinsics)
            recall.append((m & truth).sum() / truth.sum())
            table.append((m & ~truth & ~on_object).sum())
            objects.append((m & on_object).sum())
            hand.remove()
    assert np.median(recall) == pytest.approx(1.0, abs=0.002) and min(recall) > 0.99
    assert np.median(table) == pytest.approx(176, abs=20) and max(table) < 450
    assert np.median(objects) > 200
