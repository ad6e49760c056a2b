"""The policy's 3D check against the simulator's truth: a grasp that passes the check clears the hand by at least
the clearance asked, by ``getClosestPoints`` on the robot's own links.

Points stand in for the hand (tiny spheres in PyBullet, the same points given to :func:`hand_hits`), spread
around the robot end in its own frame; the grasps are posed as the policy poses them, from three camera poses
(the observation pose, one turned about the vertical, one turned and tilted), each also with the gripper turned
half a turn (the wrist camera on the other side). The truth sweeps what a trial's truth sweeps
(``_gripper_truth``): ``FreeGripper(wrist=True)`` down the approach, through the closing and up the lift.
"""

from __future__ import annotations

import numpy as np
import pytest

from qfaap.policy.config import PolicyConfig
from qfaap.policy.gripper import hand_hits
from qfaap.policy.grasp_policy import grasp_to_robot
from qfaap.sim._bullet import connect
from qfaap.sim.robot import LIFT_HEIGHT, FreeGripper, gripper_body_distances
from test_pose import CAMERAS, INTR, poses_of, random_grasps

SPHERE_M = 0.0005
POINTS_PER_POSE = 60
#: the gripper frame (u, v, w mm) the points are drawn in: the robot end, its approach and its lift, and a rim
BOX_MM = ((-80.0, 80.0), (-80.0, 115.0), (-25.0, 310.0))


def _points_around(poses, i: int, rng: np.random.Generator) -> np.ndarray:
    """Points (camera frame, m) drawn uniformly in :data:`BOX_MM` of grasp ``i``'s gripper frame."""
    uvw = np.stack([rng.uniform(lo, hi, POINTS_PER_POSE) for lo, hi in BOX_MM], axis=1) / 1000.0
    axes = poses.axes[i]
    frame = np.stack([axes[:, 1], axes[:, 0], -axes[:, 2]], axis=1)   # columns: u, v, w in the camera frame
    return poses.tcp[i] + uvw @ frame.T


@pytest.fixture(scope="module")
def measured():
    """Per point: the truth (m) and whether the check with the default margin lets it pass."""
    cfg = PolicyConfig()
    clearance = cfg.safeguard_clearance_mm + cfg.check_margin_mm
    rng = np.random.default_rng(11)
    client = connect()
    try:
        gripper = FreeGripper(client, wrist=True)
        shape = client.createCollisionShape(client.GEOM_SPHERE, radius=SPHERE_M)
        spheres = [client.createMultiBody(0, shape, -1, [0.0, 0.0, -5.0]) for _ in range(POINTS_PER_POSE)]
        truth, passed = [], []
        for T in CAMERAS.values():
            depth = np.full((224, 224), rng.uniform(0.55, 0.68), np.float32)
            grasps = random_grasps(rng, 4)
            for turned in (False, True):
                poses = poses_of(grasps, depth, T, cfg)
                poses = poses.turned() if turned else poses
                for i, g in enumerate(grasps):
                    pts = _points_around(poses, i, rng)
                    for body, p in zip(spheres, pts @ T[:3, :3].T + T[:3, 3]):
                        client.resetBasePositionAndOrientation(body, p.tolist(), [0.0, 0.0, 0.0, 1.0])
                    rg = grasp_to_robot(g, depth, INTR, T, cfg, turned=turned)
                    truth.append(gripper_body_distances(client, spheres, rg.position, rg.yaw, rg.stroke,
                                                        gripper=gripper, closing=True, lift_height=LIFT_HEIGHT,
                                                        max_distance=0.2) + SPHERE_M)
                    passed.append([hand_hits(p[None], poses.tcp[i:i + 1], poses.axes[i:i + 1],
                                             poses.opening_mm[i:i + 1], clearance)[0] == 0 for p in pts])
        return np.concatenate(truth), np.concatenate(passed), cfg
    finally:
        client.disconnect()


def test_a_passed_check_clears_the_hand_by_the_clearance(measured):
    truth, passed, cfg = measured
    assert 0.3 < passed.mean() < 0.8      # the points straddle the envelope's boundary
    assert truth[passed].min() >= cfg.safeguard_clearance_mm / 1000.0, 1000 * truth[passed].min()


def test_the_check_flags_what_touches_and_lets_the_far_pass(measured):
    truth, passed, cfg = measured
    assert not passed[truth < cfg.safeguard_clearance_mm / 1000.0].any()
    assert (truth < 0).any() and not passed[truth < 0].any()          # points inside the robot end
    # the slabs are hulls per band (the wrist's camera and link 6 share one near 171-177 mm): at most ~30 mm
    # more conservative than the meshes
    far = (cfg.safeguard_clearance_mm + cfg.check_margin_mm + 35.0) / 1000.0
    assert passed[truth > far].all()
