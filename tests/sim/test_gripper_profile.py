"""The policy's gripper table is the simulator's gripper: two openings measured again agree with the file."""

from __future__ import annotations

import json

import numpy as np

from helpers import load_script
from qfaap.policy.gripper import PROFILE


def test_the_shipped_table_matches_the_simulators_gripper():
    profile = load_script("gripper_profile")
    stored = json.loads(PROFILE.read_text())
    fresh = profile.measure([36.0, 84.0])
    assert fresh["bands_mm"] == stored["bands_mm"]
    for opening, rows in zip(fresh["openings_mm"], fresh["slabs"]):
        old = stored["slabs"][stored["openings_mm"].index(opening)]
        for band, (a, b) in enumerate(zip(rows, old)):
            assert a.keys() == b.keys(), (opening, band)
            for side in a:
                assert np.allclose(a[side], b[side], atol=0.2), (opening, band, side)
