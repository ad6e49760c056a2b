"""The simulator's truth of a grasp: the gripper's 3D distance to the hand, and the pair layout's free gap."""

from __future__ import annotations

import math
import struct
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from qfaap.sim._bullet import SimError, connect, link_pose, rpy_matrix
from qfaap.sim.robot import (GRIPPER_MAX_OPENING, PREGRASP_HEIGHT, FreeGripper, approach_path, free_gripper_urdf,
                             gripper_hand_distance, opening_to_q)
from qfaap.sim.scene import Scene, check_pair_gap

#: PyBullet's convex hulls (the gripper's STL meshes) carry a 1 mm collision margin: its distances are that much
#: shorter than the distance to the mesh itself
HULL_MARGIN = 0.001


def _stl_vertices(path: str) -> np.ndarray:
    data = open(path, "rb").read()
    n = struct.unpack("<I", data[80:84])[0]
    rows = np.frombuffer(data[84:84 + 50 * n], dtype=np.dtype([("n", "<3f4"), ("v", "<9f4"), ("a", "<u2")]))
    return rows["v"].reshape(-1, 3).astype(np.float64)


def _mesh_vertices(client, gripper: FreeGripper) -> np.ndarray:
    """Every collision-mesh vertex of the posed gripper in the world, from the STL files and the link frames."""
    out = []
    for link in ET.fromstring(free_gripper_urdf()).findall("link"):
        col = link.find("collision")
        if col is None:
            continue
        origin = col.find("origin")
        xyz = np.array([float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()])
        rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
        name = link.get("name")
        T = link_pose(client, gripper.body, -1 if name == "xarm_gripper_base_link" else gripper.gripper.links[name])
        V = _stl_vertices(col.find("geometry/mesh").get("filename")) @ rpy_matrix(*rpy).T + xyz
        out.append(V @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(out)


@pytest.fixture
def client():
    c = connect()
    yield c
    c.disconnect()


def test_approach_path_spacing_and_ends():
    p = approach_path([0.4, 0.1, 0.3])
    assert p.shape == (21, 3) and np.allclose(p[0], [0.4, 0.1, 0.3 + PREGRASP_HEIGHT]) and np.allclose(p[-1],
                                                                                                 [0.4, 0.1, 0.3])
    assert np.all(np.diff(p[:, 2]) < 0) and np.max(-np.diff(p[:, 2])) <= 0.005 + 1e-12
    assert len(approach_path([0, 0, 0], 0.1, 0.003)) == 35          # ceil(0.1 / 0.003) = 34 steps
    with pytest.raises(SimError, match="step must be > 0"):
        approach_path([0, 0, 0], step=0.0)


def test_distance_to_a_slab_below_is_the_lowest_fingertip(client):
    """A flat "hand" under the grasp: the distance is the lowest mesh vertex's height above it, less the margin."""
    top = 0.30
    slab = client.createMultiBody(0, client.createCollisionShape(client.GEOM_BOX, halfExtents=[0.5, 0.5, 0.01]), -1,
                                  [0.3, 0.0, top - 0.01])
    g = FreeGripper(client)
    tcp = np.array([0.32, 0.04, 0.35])
    got = {}
    for opening in (0.2, 0.04, 0.0):   # 0.2 m: clipped to the stroke
        for yaw in (0.0, 0.9):
            d = gripper_hand_distance(client, slab, tcp, yaw, opening, gripper=g)
            # the caller's gripper is left at the grasp pose: its TCP where asked, fingers at the clipped opening
            assert np.allclose(g.tcp_position(), tcp, atol=1e-6)
            assert g.gripper.q() == pytest.approx(opening_to_q(min(opening, GRIPPER_MAX_OPENING)), abs=1e-9)
            lowest = _mesh_vertices(client, g)[:, 2].min()
            assert d == pytest.approx(lowest - top - HULL_MARGIN, abs=5e-5), (opening, yaw)
            got[opening, yaw] = d
    # the fingertips of the open gripper sit above the TCP (~7 mm; sim.md 1.5), closing brings them below it
    assert 0.05 < got[0.2, 0.0] - HULL_MARGIN < 0.06 and got[0.0, 0.0] < got[0.04, 0.0] < got[0.2, 0.0]
    assert got[0.2, 0.0] == pytest.approx(got[0.2, 0.9], abs=1e-6)   # a turn about the vertical changes nothing


def test_the_approach_counts_not_only_the_grasp_pose(client):
    """A sphere above the pre-grasp pose: only the start of the descent comes near it (analytic distance)."""
    g = FreeGripper(client)
    tcp = np.array([0.30, 0.10, 0.35])
    g.teleport(tcp, 0.4)
    top = _mesh_vertices(client, g)[:, 2].max()          # the flat mounting face, on the tool axis
    r, clear = 0.01, 0.02
    centre = [tcp[0], tcp[1], top + PREGRASP_HEIGHT + clear + r]
    sphere = client.createMultiBody(0, client.createCollisionShape(client.GEOM_SPHERE, radius=r), -1, centre)
    d = gripper_hand_distance(client, sphere, tcp, 0.4, 0.084, gripper=g)
    assert d == pytest.approx(clear - HULL_MARGIN, abs=5e-5)
    at_grasp = min(pt[8] for pt in client.getClosestPoints(g.body, sphere, 1.0))
    assert at_grasp == pytest.approx(clear + PREGRASP_HEIGHT - HULL_MARGIN, abs=5e-5)
    # without a pre-grasp descent only the grasp pose counts; nothing within max_distance -> max_distance
    assert gripper_hand_distance(client, sphere, tcp, 0.4, 0.084, pregrasp_height=0.0, gripper=g) == pytest.approx(
        at_grasp, abs=1e-9)
    assert gripper_hand_distance(client, sphere, tcp, 0.4, 0.084, gripper=g, max_distance=0.01) == 0.01


def test_own_gripper_is_removed_and_the_scene_is_left_alone(client):
    box = client.createMultiBody(1.0, client.createCollisionShape(client.GEOM_BOX, halfExtents=[0.02] * 3), -1,
                                 [0.3, 0.0, 0.32])
    before = (client.getNumBodies(), client.getBasePositionAndOrientation(box), client.getBaseVelocity(box))
    d = gripper_hand_distance(client, box, [0.3, 0.0, 0.33], 0.0, 0.084)
    assert 0.0 < d < 0.03   # the open fingers (84 mm) straddle the 40 mm box: about 22 mm on each side
    assert (client.getNumBodies(), client.getBasePositionAndOrientation(box), client.getBaseVelocity(box)) == before


# ----------------------------------------------------------------------------- the pair layout's free gap

def _pair_state(sc: Scene) -> list:
    c = sc.client
    return [(o.object_id, o.scale, c.getBasePositionAndOrientation(o.body)) for o in sc.objects]


def test_pair_gap_is_the_asked_free_gap():
    from qfaap.trials.protocols import unit_objects

    with Scene(224) as sc:
        for gap in (0.0, 0.04, 0.08, 0.12):
            for unit, trial in ((0, 0), (3, 1), (7, 2)):
                sc.build("pair", 0, unit * 1000 + trial, split="novel", object_ids=unit_objects("nd-acc", unit),
                         pair_gap=gap)
                a, b = sc.object_bodies()
                pts = sc.client.getClosestPoints(a, b, 1.0)
                measured = min(pt[8] for pt in pts)
                assert abs(measured - gap) < 0.005, (gap, unit, trial, measured)
                assert sc.object_gap(a, b) == pytest.approx(measured)
                # both rest on the table, in view
                assert all(sc._in_view(o) for o in sc.objects)
                assert all(np.linalg.norm(sc.client.getBaseVelocity(o.body)[0]) < 0.01 for o in sc.objects)


def test_no_pair_gap_keeps_the_old_layout_bit_for_bit():
    from qfaap.trials.protocols import unit_objects

    objs = unit_objects("nd-acc", 2)
    with Scene(224) as a, Scene(224) as b:
        a.build("pair", 0, 2001, split="novel", object_ids=objs)
        b.build("pair", 0, 2001, split="novel", object_ids=objs, pair_gap=None)
        assert _pair_state(a) == _pair_state(b)
        # the gap layout draws the same stream: the same orientations and colours, only the spacing differs
        b.build("pair", 0, 2001, split="novel", object_ids=objs, pair_gap=0.08)
        assert [s[0] for s in _pair_state(a)] == [s[0] for s in _pair_state(b)]


def test_bad_pair_gaps_are_one_line_errors():
    with Scene(224) as sc:
        for bad, what in ((-0.01, "within 0-0.12 m"), (0.5, "within 0-0.12 m"), ("wide", "a number of metres")):
            with pytest.raises(SimError, match=what) as err:
                sc.build("pair", 0, 0, pair_gap=bad)
            assert "\n" not in str(err.value)
    assert check_pair_gap(0.05) == 0.05 and math.isclose(check_pair_gap("0.1"), 0.1)
