"""One source for the robot's constants: the simulator's robot, the policy's profile and its settings read the
same numbers from :mod:`qfaap.sim.xarm` (a change there that one of them missed fails here)."""

from __future__ import annotations

import inspect
import json

import numpy as np
import pytest

from qfaap.policy.config import PolicyConfig
from qfaap.policy.gripper import APPROACH_MM, LIFT_MM, PROFILE, load_gripper
from qfaap.sim import xarm
from qfaap.sim._bullet import connect, link_pose
from qfaap.sim.robot import FreeGripper, Robot, approach_path, closing_path, opening_to_q


def test_the_policy_reads_the_robots_stroke_approach_and_lift():
    assert PolicyConfig().max_stroke == xarm.GRIPPER_MAX_OPENING
    assert APPROACH_MM == pytest.approx(1000 * xarm.PREGRASP_HEIGHT) and LIFT_MM == pytest.approx(1000 * xarm.LIFT_HEIGHT)
    defaults = inspect.signature(Robot.execute_grasp).parameters
    assert defaults["pregrasp_height"].default == xarm.PREGRASP_HEIGHT
    assert defaults["lift_height"].default == xarm.LIFT_HEIGHT
    assert np.allclose(approach_path([0, 0, 0])[0], [0, 0, xarm.PREGRASP_HEIGHT])
    # the closing sweep ends where the profile's closed row was measured
    assert closing_path(0.05)[-1] == xarm.GRIPPER_CLOSED_Q
    assert opening_to_q(1.0) < opening_to_q(xarm.GRIPPER_MAX_OPENING) <= xarm.GRIPPER_CLOSED_Q


def test_the_profile_spans_the_stroke():
    data = json.loads(PROFILE.read_text())
    openings = load_gripper().openings_mm
    assert openings[0] == 0.0 and openings[-1] == pytest.approx(1000 * xarm.GRIPPER_MAX_OPENING)
    assert np.all(np.diff(openings) > 0), data["openings_mm"]


def test_the_simulators_wrist_is_the_one_in_xarm():
    client = connect()
    try:
        g = FreeGripper(client, wrist=True)
        g.teleport([0.3, 0.1, 0.5], 0.0)
        links = g.gripper.links
        tcp = link_pose(client, g.body, links["link_tcp"])
        flange = link_pose(client, g.body, links["camera_body"])   # fixed to the gripper base at the flange
        assert np.allclose(np.linalg.inv(flange) @ tcp[:, 3], [0, 0, xarm.TCP_OFFSET, 1], atol=1e-6)
        assert np.allclose(tcp[:3, :3], xarm.tool_down(0.0), atol=1e-6)
        # the housing: a box of CAMERA_BODY_SIZE at camera_body_centre() in the flange frame
        _, _, kind, size, _, centre, _ = client.getCollisionShapeData(g.body, links["camera_body"])[0]
        assert kind == client.GEOM_BOX and np.allclose(size, xarm.CAMERA_BODY_SIZE, atol=1e-9)
        assert np.allclose(centre, xarm.camera_body_centre(), atol=1e-6)
        # link 6: a disc of FLANGE_DISC's radius and length (PyBullet meshes the cylinder: its bounding box)
        radius, length, _ = xarm.FLANGE_DISC
        lo, hi = (np.asarray(v) for v in client.getAABB(g.body, links["link6"]))
        pad = (hi - lo) - [2 * radius, 2 * radius, length]   # PyBullet pads a box by its margins, the same way round
        assert np.ptp(pad) < 1e-4 and 0.0 <= pad[0] < 8e-3, hi - lo
        robot = Robot(client)
        robot.reset_joints(robot.ik(xarm.OBSERVATION_TCP, xarm.OBSERVATION_YAW))
        assert np.allclose(robot.camera_pose(), robot.flange_pose() @ xarm.CAMERA_IN_FLANGE)
        assert np.allclose(robot.tcp_pose()[:3, 3], xarm.OBSERVATION_TCP, atol=2e-3)
    finally:
        client.disconnect()
