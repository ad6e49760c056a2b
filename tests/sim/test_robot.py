import math

import numpy as np
import pytest

from qfaap.sim._bullet import UnreachableError, connect
from qfaap.sim.robot import OBSERVATION_TCP, FreeGripper, Robot, mdh_forward, opening_to_q, q_to_opening
from qfaap.sim.scene import TABLE_TOP, Scene


@pytest.fixture(scope="module")
def robot():
    client = connect()
    yield Robot(client)
    client.disconnect()


def test_fk_matches_published_mdh(robot):
    rng = np.random.default_rng(1)
    for _ in range(60):
        q = rng.uniform(robot.lower, robot.upper)
        for j, v in zip(robot.arm_joints, q):
            robot.client.resetJointState(robot.body, j, v)
        T = robot.flange_pose()
        M = mdh_forward(q)
        assert np.abs(T[:3, 3] - M[:3, 3]).max() < 1e-4
        assert np.abs(T[:3, :3] - M[:3, :3]).max() < 1e-4


def test_zero_pose_flange_and_camera(robot):
    robot.reset_joints(np.zeros(6))
    T = robot.flange_pose()
    np.testing.assert_allclose(T[:3, 3], [0.150, 0.0, 0.238], atol=1e-6)
    assert T[2, 2] == pytest.approx(-1.0)                 # tool pointing down
    C = robot.camera_pose()
    np.testing.assert_allclose(C[:3, 3] - T[:3, 3], [0.06746, 0.0325, -0.0237], atol=1e-6)
    np.testing.assert_allclose(C[:3, 2], [0, 0, -1], atol=1e-9)   # looks along the tool


def _tool_error(robot, q, pos, yaw):
    T = robot.fk(q)
    R = T[:3, :3]
    want_x = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    return np.linalg.norm(T[:3, 3] - np.asarray(pos)), R[2, 2], float(R[:, 0] @ want_x)


def test_ik_reaches_observation_pose(robot):
    q = robot.ik(OBSERVATION_TCP, 0.0)
    err, zz, xx = _tool_error(robot, q, OBSERVATION_TCP, 0.0)
    assert err < 1e-3 and zz < -0.9999 and xx > 0.9999
    assert np.all(q >= robot.lower) and np.all(q <= robot.upper)


def test_ik_random_table_poses(robot):
    rng = np.random.default_rng(2)
    for _ in range(15):
        pos = (rng.uniform(0.35, 0.65), rng.uniform(-0.1, 0.25), TABLE_TOP + rng.uniform(0.01, 0.15))
        yaw = rng.uniform(-math.pi / 2, math.pi / 2)
        q = robot.ik(pos, yaw)
        err, zz, xx = _tool_error(robot, q, pos, yaw)
        assert err < 1e-3 and zz < -0.9999 and xx > 0.9999


def test_unreachable_pose_is_an_error(robot):
    with pytest.raises(UnreachableError, match="unreachable"):
        robot.ik((1.5, 0.0, 0.5), 0.0)


def test_gripper_opening_round_trip():
    for w in (0.0, 0.02, 0.05, 0.084):
        assert q_to_opening(opening_to_q(w)) == pytest.approx(w, abs=1e-4)
    assert opening_to_q(0.0869) == pytest.approx(0.0, abs=0.02)


def _box_scene():
    sc = Scene(with_robot=True)
    c = sc.client
    centre = sc.view_centre()
    half = [0.02, 0.015, 0.025]
    col = c.createCollisionShape(c.GEOM_BOX, halfExtents=half)
    vis = c.createVisualShape(c.GEOM_BOX, halfExtents=half, rgbaColor=[0.2, 0.4, 0.9, 1])
    box = c.createMultiBody(0.1, col, vis, [centre[0], centre[1], TABLE_TOP + half[2] + 0.001])
    c.changeDynamics(box, -1, lateralFriction=1.0)
    for _ in range(60):
        c.stepSimulation()
    return sc, box


def test_grasp_lifts_isolated_box():
    sc, box = _box_scene()
    try:
        pos = np.array(sc.client.getBasePositionAndOrientation(box)[0])
        # close across the 30 mm side: the gripper's closing axis is its y, turned by yaw
        res = sc.robot.execute_grasp([pos[0], pos[1], TABLE_TOP + 0.025], 0.0, 0.06, box)
        assert res.reached and res.lifted, res
        assert res.object_rise > 0.05
    finally:
        sc.close()


def test_free_gripper_lifts_box_and_misses_air():
    sc, box = _box_scene()
    try:
        c = sc.client
        g = FreeGripper(c)
        state = c.saveState()
        pos = np.array(c.getBasePositionAndOrientation(box)[0])
        assert g.try_grasp([pos[0], pos[1], TABLE_TOP + 0.025], 0.0, 0.06, box)
        c.restoreState(state)
        assert not g.try_grasp([pos[0] + 0.1, pos[1], TABLE_TOP + 0.025], 0.0, 0.06, box)
    finally:
        sc.close()


def test_unreachable_grasp_is_reported_not_attempted():
    sc, box = _box_scene()
    try:
        before = sc.robot.joints()
        res = sc.robot.execute_grasp([1.4, 0.0, TABLE_TOP + 0.02], 0.0, 0.06, box)
        assert not res.reached and not res.lifted and res.steps == 0
        np.testing.assert_allclose(sc.robot.joints(), before, atol=1e-9)
    finally:
        sc.close()
