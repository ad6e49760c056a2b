"""The scene reading's named steps (qfaap.policy.reading) on small synthetic depth frames: a flat table 0.6 m
below a straight-down camera, box objects, and a hand as a bar of given height and thickness."""

from __future__ import annotations

import numpy as np
import pytest

from qfaap.policy.reading import (HAND_THICKNESS_M, local_width_px, object_pixels, read_scene, steep_hand,
                                  table_plane)
from qfaap.policy.tabletop import TabletopError, height_above_plane
from qfaap.sim.camera import Intrinsics

SIZE = 120
INTR = Intrinsics.centred(SIZE, fx=300.0)   # 2 mm per px on the table
TABLE = 0.6


def frame() -> np.ndarray:
    return np.full((SIZE, SIZE), TABLE, np.float32)


def put(depth: np.ndarray, rows: slice, cols: slice, height_m: float) -> np.ndarray:
    depth[rows, cols] = TABLE - height_m
    return depth


def mask(rows: slice, cols: slice) -> np.ndarray:
    m = np.zeros((SIZE, SIZE), bool)
    m[rows, cols] = True
    return m


def read(depth, hand, **kw):
    return read_scene(depth, hand, INTR, free=True, object_height_m=0.005, **kw)


OBJECT = (slice(50, 70), slice(40, 60))         # a 40 x 40 mm box, 20 mm tall


def test_the_table_and_the_objects_above_it():
    d = put(frame(), *OBJECT, 0.02)
    hand = mask(slice(0, 20), slice(0, 120))
    put(d, slice(0, 20), slice(0, 120), 0.05)
    p = table_plane(d, hand, INTR)
    assert abs(p.offset - TABLE) < 1e-3 and p.normal[2] == pytest.approx(-1.0, abs=1e-3)
    objects = object_pixels(height_above_plane(d, INTR, p), hand, 0.005)
    assert objects[OBJECT].all() and objects.sum() == 400        # the hand is no object
    with pytest.raises(TabletopError):
        table_plane(np.full((SIZE, SIZE), np.nan, np.float32), None, INTR)


def test_a_hand_resting_beside_an_object_touches_it_the_far_one_is_free():
    d = put(frame(), *OBJECT, 0.02)
    put(d, slice(50, 70), slice(90, 110), 0.02)                  # a second box, 60 mm away
    hand_cols = slice(61, 80)                                     # 2 mm from the first box, 20 mm thick
    put(d, slice(30, 90), hand_cols, 0.02)
    r = read(d, mask(slice(30, 90), hand_cols))
    assert r.touching[OBJECT].all() and not r.free[OBJECT].any()
    assert r.free[50:70, 90:110].all()


def test_a_forearm_passing_high_over_an_object_only_overhangs_it():
    d = put(frame(), *OBJECT, 0.02)
    arm = (slice(20, 100), slice(40, 60))                         # right over the box, 40 mm wide
    put(d, *arm, 0.12)                                            # its top 120 mm up: underside ~80 mm up
    r = read(d, mask(*arm))
    # the box is hidden under the arm; only a box beside the arm's path is seen, and it is free
    d2 = put(frame(), slice(50, 70), slice(62, 82), 0.02)
    put(d2, *arm, 0.12)
    r2 = read(d2, mask(*arm), clearance_m=0.0)
    assert not r2.touching.any() and r2.free[50:70, 62:82].all()
    # the same arm lying low (its underside on the box's top) touches it
    d3 = put(frame(), slice(50, 70), slice(62, 82), 0.02)
    put(d3, *arm, 0.02 + 0.04)
    assert read(d3, mask(*arm), clearance_m=0.0).touching[50:70, 62:82].all()
    assert r.objects.sum() == 0


def test_a_finger_pointing_down_at_an_object_touches_it():
    """Seen from above, a steep finger's tip is hidden below its seen surface: by its width alone it would
    hang 40 mm over the box; the slope says it runs down to it."""
    d = put(frame(), slice(50, 70), slice(62, 82), 0.02)
    finger = (slice(40, 80), slice(40, 61))
    cols = np.arange(40, 61)
    heights = 0.06 + (60 - cols) * 0.004                          # rises 2 mm per mm away from the box
    d[finger] = TABLE - heights[None, :]
    hand = mask(*finger)
    r = read(d, hand, clearance_m=0.0)
    assert steep_hand(hand, r.height, d, INTR)[finger].any()
    assert r.touching[50:70, 62:82].all()


def test_free_objects_keep_the_clearance_from_the_hand():
    d = put(frame(), slice(40, 80), slice(20, 100), 0.02)         # one long box
    put(d, slice(0, 20), slice(20, 40), 0.08)                     # a hand 20 mm above the box's end, clear
    hand = mask(slice(0, 20), slice(20, 40))
    r = read(d, hand, clearance_m=0.0)
    assert r.free[40:80, 20:100].all()
    r = read(d, hand, clearance_m=0.08)     # 80 mm: the end nearest the hand (~73 mm in 3D) is left out
    assert not r.free[40, 20] and r.free[79, 99]


def test_local_width_is_the_widest_disc_covering_a_pixel():
    m = np.zeros((60, 80), bool)
    m[10:50, 5:45] = True          # a palm 40 px wide
    m[26:32, 45:75] = True         # a finger 6 px wide beside it
    w = local_width_px(m)
    assert w[30, 25] == 40 and w[28, 65] == 6 and w[0, 0] == 0
    assert local_width_px(m, max_px=20)[30, 25] == 20
    assert HAND_THICKNESS_M[0] < HAND_THICKNESS_M[1]


def test_a_hand_that_leaves_the_view_goes_on_past_its_edge_when_asked():
    from qfaap.policy.reading import beyond_view_points

    depth = put(frame(), slice(0, 30), slice(50, 60), 0.05)     # a forearm entering at the top edge, 0.55 m away
    hand = mask(slice(0, 30), slice(50, 60))
    plain = read_scene(depth, hand, INTR, points3d=True).scene.hand
    assert len(plain) == hand.sum()
    reading = read_scene(depth, hand, INTR, points3d=True, beyond_view_m=0.04)
    beyond = reading.scene.hand[len(plain):]
    assert len(reading.scene.hand) > len(plain)
    # past the top edge (rows < 0 seen from the camera), at the forearm's depth, across its ten columns,
    # reaching 40 mm out
    v = beyond[:, 1] / beyond[:, 2] * INTR.fy + INTR.cy
    u = beyond[:, 0] / beyond[:, 2] * INTR.fx + INTR.cx
    assert (v < 0).all() and np.allclose(beyond[:, 2], TABLE - 0.05)
    assert set(np.round(u).astype(int)) == set(range(50, 60))
    px_m = (TABLE - 0.05) / INTR.fy                              # one pixel at the forearm's depth
    assert 0.04 <= -v.min() * px_m + 1e-9 < 0.04 + 2 * px_m
    # off by default, and nothing to continue where the hand keeps off the border
    assert len(beyond_view_points(reading.points, hand, INTR, 0.0)) == 0
    inside = mask(slice(20, 40), slice(50, 60))
    assert len(beyond_view_points(reading.points, inside, INTR, 0.04)) == 0
