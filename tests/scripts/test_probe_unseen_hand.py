"""scripts/probe_unseen_hand.py: the solid under a seen surface, and the published CH-Rate trial it explains."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import load_script

from qfaap.policy.tabletop import Plane

pytest.importorskip("pybullet")


def test_the_seen_points_are_extruded_down_to_the_table_and_no_further():
    probe = load_script("probe_unseen_hand")
    table = Plane(normal=np.array([0.0, 0.0, -1.0]), offset=0.6, inlier_fraction=1.0)   # z = 0.6 m, camera above
    seen = np.array([[0.0, 0.0, 0.57], [0.01, 0.0, 0.59]])                          # 30 and 10 mm above it
    solid = probe.extruded(seen, table)
    assert len(solid) == 2 + 10 + 3       # every 3 mm below each point, down to the table and never past it
    assert solid[:, 2].max() <= 0.6 + 1e-9 and np.isclose(solid[:, 2].min(), 0.57)
    assert np.allclose(np.sort(solid[solid[:, 0] == 0.01, 2]), [0.59, 0.593, 0.596, 0.599])
    assert probe.extruded(seen[:0], table).shape == (0, 3)


@pytest.mark.slow
def test_the_published_unsafe_trial_has_its_closest_hand_point_outside_the_view(capsys):
    probe = load_script("probe_unseen_hand")
    assert probe.main(["ch-rate/0/1"]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("ch-rate/0/1: recommended 9.2 mm from the hand") and "outside the view" in line
    assert line.endswith("check hits: seen 0, extruded to the table 0")
