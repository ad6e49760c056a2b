"""Table plane by RANSAC, heights above it, and the region grown from the hand over the depth image."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qfaap.policy.tabletop import (TabletopError, adjacent_region, fit_table_plane, grow_region, height_above_plane,
                                   touching_seeds)
from qfaap.sim.camera import Intrinsics

SIZE = 120
INTR = Intrinsics.centred(SIZE)


def _plane_depth(normal, offset, intr=INTR) -> np.ndarray:
    """z-depth of the plane n.X + c = 0 seen through every pixel (ray X = z (x_n, y_n, 1))."""
    v, u = np.mgrid[0:intr.height, 0:intr.width]
    ray = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, dtype=float)], axis=-1)
    return (-offset / (ray @ np.asarray(normal))).astype(np.float32)


def test_plane_fit_recovers_a_tilted_plane():
    # a table tilted 12 degrees about the camera's x axis, 0.65 m away along the axis
    tilt = math.radians(12)
    n = np.array([0.0, math.sin(tilt), -math.cos(tilt)])
    c = 0.65 * math.cos(tilt)
    depth = _plane_depth(n, c)
    rng = np.random.default_rng(3)
    depth += rng.normal(0, 0.0005, depth.shape).astype(np.float32)   # 0.5 mm noise
    depth[20:50, 30:70] -= 0.04                                      # a box, 4 cm nearer
    depth[80:100, 10:40] = 0.0                                       # a hole without depth
    hand = np.zeros(depth.shape, bool)
    hand[60:110, 70:110] = True
    depth[hand] = 0.45                                               # the hand is not the table
    plane = fit_table_plane(depth, INTR, exclude=hand)
    assert math.degrees(math.acos(min(1.0, abs(float(plane.normal @ n))))) < 0.3
    assert np.sign(plane.normal @ n) > 0 and plane.offset == pytest.approx(c, abs=0.002)   # faces the camera
    h = height_above_plane(depth, INTR, plane)
    table = np.ones(depth.shape, bool)
    table[20:50, 30:70] = table[80:100, 10:40] = False
    table &= ~hand
    assert np.abs(h[table]).max() < 0.003
    # the box: 4 cm nearer along the ray, i.e. 4 cm * cos(angle to the normal) above the table
    assert float(np.median(h[25:45, 35:65])) == pytest.approx(0.04 * math.cos(tilt), abs=0.003)
    assert np.isnan(h[90, 20])


def test_plane_fit_needs_a_plane():
    with pytest.raises(TabletopError, match="valid pixels"):
        fit_table_plane(np.zeros((10, 10), np.float32), INTR)
    rng = np.random.default_rng(0)
    scatter = rng.uniform(0.3, 1.0, (SIZE, SIZE)).astype(np.float32)   # no plane holds a fifth of these
    with pytest.raises(TabletopError, match="no dominant plane"):
        fit_table_plane(scatter, INTR)


def _scene():
    """A flat table at 0.6 m, a hand, boxes A (against the hand), B (against A, 2 mm step), C (against A,
    20 mm step), D (apart)."""
    depth = np.full((SIZE, SIZE), 0.6, np.float32)
    hand = np.zeros_like(depth, dtype=bool)
    hand[40:70, 10:30] = True
    depth[hand] = 0.57
    boxes = {"A": (slice(40, 70), slice(31, 55), 0.55), "B": (slice(45, 65), slice(55, 75), 0.552),
             "C": (slice(70, 90), slice(35, 50), 0.57), "D": (slice(5, 20), slice(90, 110), 0.55)}
    masks = {}
    for k, (r, c, z) in boxes.items():
        depth[r, c] = z
        masks[k] = np.zeros_like(hand)
        masks[k][r, c] = True
    return depth, hand, masks


def test_region_growth_stops_at_a_depth_step_and_joins_a_touching_box():
    depth, hand, m = _scene()
    above = (depth < 0.599) & ~hand
    seeds = touching_seeds(hand, above, 2)
    assert seeds.any() and not (seeds & ~m["A"]).any()   # only A lies against the hand
    region = grow_region(depth, seeds, above, jump=0.005)
    np.testing.assert_array_equal(region, m["A"] | m["B"])
    # a smaller jump stops at B's 2 mm step too; a larger one crosses C's 20 mm step
    np.testing.assert_array_equal(grow_region(depth, seeds, above, jump=0.001), m["A"])
    np.testing.assert_array_equal(grow_region(depth, seeds, above, jump=0.03), m["A"] | m["B"] | m["C"])


def test_adjacent_region_from_the_depth_image_alone():
    depth, hand, m = _scene()
    region = adjacent_region(depth, hand, INTR, height=0.005, jump=0.005, touch=0.004)
    np.testing.assert_array_equal(region, m["A"] | m["B"])
    # a gap of 6 px (~6 mm at 0.6 m) between hand and A: a 4 mm touch misses it, 10 mm reaches it
    depth2, hand2 = depth.copy(), hand.copy()
    hand2[:, 25:30] = False
    depth2[40:70, 25:30] = 0.6
    assert not adjacent_region(depth2, hand2, INTR, touch=0.004).any()
    np.testing.assert_array_equal(adjacent_region(depth2, hand2, INTR, touch=0.01), m["A"] | m["B"])
    assert not adjacent_region(depth, np.zeros_like(hand), INTR).any()
    with pytest.raises(TabletopError, match="does not fit"):
        adjacent_region(depth, hand[:10], INTR)


def test_seed_depth_gate_drops_an_object_seen_far_below_the_hand():
    depth, hand, m = _scene()           # hand at 0.57 m, A at 0.55 m beside it (2 cm nearer the camera)
    above = (depth < 0.599) & ~hand
    assert (touching_seeds(hand, above, 2, depth=depth, seed_depth=0.025) & m["A"]).any()
    assert not touching_seeds(hand, above, 2, depth=depth, seed_depth=0.015).any()   # 20 mm apart in depth
    # in the full chain: the gate decides whether A and what touches it are excluded
    np.testing.assert_array_equal(adjacent_region(depth, hand, INTR, jump=0.005, touch=0.004, seed_depth=0.025),
                                  m["A"] | m["B"])
    assert not adjacent_region(depth, hand, INTR, jump=0.005, touch=0.004, seed_depth=0.015).any()
    with pytest.raises(TabletopError, match="seed_depth"):
        touching_seeds(hand, above, 2, seed_depth=0.01)
