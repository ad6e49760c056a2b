"""The policy's gripper table is the simulator's robot end: two openings and the wrist measured again agree with
the file, and the file is in the right-handed gripper frame the policy checks in."""

from __future__ import annotations

import json

import numpy as np

from helpers import load_script
from qfaap.policy.gripper import PROFILE


def _same_rows(fresh: list[dict], stored: list[dict], what: str) -> None:
    """Closing-axis edges (ray hits) agree to 0.2 mm; jaw-axis edges to one ray spacing, since a ray that grazes
    a mesh edge hits or misses with the joints' settle after the previous opening."""
    v_tol = load_script("gripper_profile").V_STEP_MM + 1e-6
    assert len(fresh) == len(stored), what
    for band, (a, b) in enumerate(zip(fresh, stored)):
        assert a.keys() == b.keys(), (what, band)
        for side in a:
            assert np.allclose(a[side][:2], b[side][:2], atol=0.2), (what, band, side)
            assert np.allclose(a[side][2:], b[side][2:], atol=v_tol), (what, band, side)


def test_the_shipped_table_matches_the_simulators_robot_end():
    profile = load_script("gripper_profile")
    stored = json.loads(PROFILE.read_text())
    fresh = profile.measure([36.0, 84.0])
    assert fresh["format"] == stored["format"] == "qfaap-gripper-slabs/2"
    assert fresh["bands_mm"] == stored["bands_mm"]
    for opening, rows in zip(fresh["openings_mm"], fresh["slabs"]):
        _same_rows(rows, stored["slabs"][stored["openings_mm"].index(opening)], f"opening {opening}")
    _same_rows(fresh["wrist"], stored["wrist"], "wrist")


def test_the_wrist_camera_sits_on_one_side_above_the_fingers():
    """The D435 housing is offset along the gripper's x (v > 0) and well above the TCP: a mirrored or
    left-out wrist (the earlier table had neither) fails here."""
    stored = json.loads(PROFILE.read_text())
    bands = np.array(stored["bands_mm"])
    occupied = [(w, row) for w, row in zip(bands, stored["wrist"]) if row]
    assert occupied, "the table holds no wrist"
    assert min(w for w, _ in occupied) > 140.0
    camera_only = [row for w, row in occupied if w < 170.0]   # below link 6's disc
    assert camera_only
    for row in camera_only:   # a slab is [u_lo, u_hi, v_lo, v_hi] in mm
        assert all(slab[2] > 50.0 and slab[3] > 70.0 for slab in row.values()), row
