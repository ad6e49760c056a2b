"""The pose the policy checks is the pose the robot executes: :func:`qfaap.policy.pose.grasp_poses` (read by the
3D check) against :func:`grasp_to_robot` (what a trial sends the robot) and the simulator's robot at that pose."""

from __future__ import annotations

import numpy as np
import pytest

from qfaap.policy.config import PolicyConfig
from qfaap.policy.grasp_policy import grasp_stroke, grasp_to_robot
from qfaap.policy.pose import STRAIGHT_DOWN, grasp_poses
from qfaap.sim._bullet import connect, link_pose
from qfaap.sim.camera import Intrinsics
from qfaap.sim.robot import FreeGripper, Robot
from qfaap.sim.xarm import CAMERA_IN_FLANGE, OBSERVATION_TCP, TCP_OFFSET, tool_down

INTR = Intrinsics.centred(224)


def camera_pose(yaw: float, tilt: float = 0.0) -> np.ndarray:
    """The eye-in-hand camera's pose with the robot at its observation position, the tool turned by ``yaw`` and
    the camera tilted by ``tilt`` about its own x axis (a camera that does not look straight down)."""
    T = np.eye(4)
    T[:3, :3] = tool_down(np.array([yaw]))[0]
    T[:3, 3] = np.asarray(OBSERVATION_TCP) - T[:3, :3] @ np.array([0.0, 0.0, TCP_OFFSET])
    C = T @ CAMERA_IN_FLANGE
    c, s = np.cos(tilt), np.sin(tilt)
    C[:3, :3] = C[:3, :3] @ np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return C


CAMERAS = {"observation": camera_pose(0.0), "turned": camera_pose(0.7), "tilted": camera_pose(-1.2, 0.35)}


def poses_of(grasps: np.ndarray, depth: np.ndarray, T: np.ndarray | None, cfg: PolicyConfig):
    return grasp_poses(grasps, INTR, grasp_depth=cfg.grasp_depth, stroke=lambda w: grasp_stroke(w, cfg),
                       depth_at=lambda r, c: float(depth[r, c]), T_base_cam=T, min_tcp_height=cfg.min_tcp_height)


def random_grasps(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.stack([rng.uniform(40, 184, n), rng.uniform(40, 184, n), rng.uniform(-np.pi / 2, np.pi / 2, n),
                     rng.uniform(5, 70, n)], axis=1)


@pytest.mark.parametrize("camera", sorted(CAMERAS))
@pytest.mark.parametrize("turned", [False, True])
def test_the_robot_grasp_is_the_checked_pose(camera, turned):
    T, cfg = CAMERAS[camera], PolicyConfig(min_tcp_height=0.02)
    rng = np.random.default_rng(3)
    depth = np.full((224, 224), 0.6, np.float32)
    grasps = random_grasps(rng, 12)
    poses = poses_of(grasps, depth, T, cfg)
    if turned:
        poses = poses.turned()
    for i, g in enumerate(grasps):
        rg = grasp_to_robot(g, depth, INTR, T, cfg, turned=turned)
        assert np.allclose(rg.position, T[:3, :3] @ poses.tcp[i] + T[:3, 3], atol=1e-9)
        assert rg.yaw == pytest.approx(poses.yaw[i])
        assert rg.stroke == pytest.approx(poses.opening_mm[i] / 1000.0)
        # the axes the check uses are the tool-down gripper's at the yaw the robot is sent, seen from the camera
        assert np.allclose(T[:3, :3] @ poses.axes[i], tool_down(np.array([rg.yaw]))[0], atol=1e-9)


def test_without_a_camera_pose_the_camera_looks_straight_down():
    cfg = PolicyConfig()
    depth = np.full((224, 224), 0.5, np.float32)
    grasps = random_grasps(np.random.default_rng(4), 6)
    a, b = poses_of(grasps, depth, None, cfg), poses_of(grasps, depth, STRAIGHT_DOWN, cfg)
    assert np.allclose(a.tcp, b.tcp) and np.allclose(a.axes, b.axes) and np.allclose(a.yaw, b.yaw)
    # the TCP lies grasp_depth beyond the surface along the optical axis when the camera looks straight down
    assert np.allclose(a.tcp[:, 2], 0.5 + cfg.grasp_depth)


def test_the_simulators_gripper_and_arm_take_the_checked_axes():
    """Teleport the free gripper and drive the arm (IK) to a robot grasp: their TCP link sits at the checked TCP
    with the checked axes, so the slabs the check poses are where the robot's links are."""
    client = connect()
    try:
        gripper, robot = FreeGripper(client, wrist=True), Robot(client)
        T, cfg = CAMERAS["turned"], PolicyConfig()
        depth = np.full((224, 224), 0.55, np.float32)
        grasps = random_grasps(np.random.default_rng(5), 3)
        poses = poses_of(grasps, depth, T, cfg)
        for i, g in enumerate(grasps):
            for turned in (False, True):
                rg = grasp_to_robot(g, depth, INTR, T, cfg, turned=turned)
                checked = poses.turned() if turned else poses
                want_R, want_p = T[:3, :3] @ checked.axes[i], T[:3, :3] @ checked.tcp[i] + T[:3, 3]
                gripper.teleport(rg.position, rg.yaw)
                got = link_pose(client, gripper.body, gripper.gripper.links["link_tcp"])
                assert np.allclose(got[:3, 3], want_p, atol=1e-6) and np.allclose(got[:3, :3], want_R, atol=1e-6)
                robot.reset_joints(robot.ik(rg.position, rg.yaw))
                got = robot.tcp_pose()
                assert np.allclose(got[:3, 3], want_p, atol=2e-3) and np.allclose(got[:3, :3], want_R, atol=2e-2)
    finally:
        client.disconnect()


@pytest.mark.parametrize("tilt_deg, about", [(0.0, "x"), (25.0, "x"), (40.0, "y"), (15.0, "xy")])
def test_a_camera_pose_from_the_table_plane_puts_base_z_along_its_normal(tilt_deg, about):
    """The table fitted to a synthetic depth image of a tilted camera: the pose's z is the table's normal,
    the table lies at base z = 0, x follows the image's x, and a camera looking straight down gets
    STRAIGHT_DOWN's rotation."""
    from qfaap.policy.pose import camera_pose_from_plane
    from qfaap.policy.tabletop import fit_table_plane

    t = np.deg2rad(tilt_deg)
    axis = {"x": [1.0, 0, 0], "y": [0, 1.0, 0], "xy": [0.6, 0.8, 0]}[about]
    k = np.array(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rot = np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K   # Rodrigues
    n = rot @ np.array([0.0, 0.0, -1.0])   # towards the camera
    intr = Intrinsics.centred(64, fx=80.0)
    v, u = np.mgrid[0:64, 0:64]
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones((64, 64))], -1)
    depth = 0.7 / -(rays @ n)   # the plane n.X + 0.7 = 0
    plane = fit_table_plane(depth, intr)
    T = camera_pose_from_plane(plane)
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R @ n, [0.0, 0.0, 1.0], atol=1e-6)    # the normal is base +z
    pts = rays.reshape(-1, 3) * depth.reshape(-1, 1)
    np.testing.assert_allclose((pts @ R.T + T[:3, 3])[:, 2], 0.0, atol=1e-6)   # the table at base z = 0
    assert T[2, 3] == pytest.approx(0.7, abs=1e-6)                  # the camera stands 0.7 m above the table
    assert (R @ [1.0, 0, 0])[0] > 0 and abs((R @ [1.0, 0, 0])[1]) < 1e-9   # image x stays in base x-z
    if tilt_deg == 0.0:
        np.testing.assert_allclose(R, STRAIGHT_DOWN[:3, :3], atol=1e-9)
