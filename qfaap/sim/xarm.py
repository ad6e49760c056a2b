"""The xArm gripper, its wrist and the eye-in-hand camera as numbers: the one source of the robot's constants.

The simulator's robot (:mod:`qfaap.sim.robot`), the gripper profile the policy checks grasps with
(``scripts/gripper_profile.py`` → ``qfaap/policy/xarm_gripper.json``) and the policy's own settings
(:class:`qfaap.policy.PolicyConfig`'s ``max_stroke``, the approach and lift its 3D check sweeps) all read
them from here, so a change reaches every one of them (``tests/sim/test_xarm.py`` ties them together).
Pure numpy: nothing here imports PyBullet.
"""

from __future__ import annotations

import numpy as np

#: m along the gripper's z axis from the flange (= the gripper base link) to the TCP (xarm_ros2 ``link_tcp``)
TCP_OFFSET = 0.172
#: m, the xArm gripper's full stroke (UFactory's specification)
GRIPPER_MAX_OPENING = 0.084
#: rad of ``drive_joint`` when the gripper is fully closed
GRIPPER_CLOSED_Q = 0.85
#: m above the TCP target where the robot's straight descent starts (``Robot.execute_grasp``)
PREGRASP_HEIGHT = 0.10
#: m the robot lifts the TCP after closing (``Robot.execute_grasp``)
LIFT_HEIGHT = 0.10

#: the real robot's observation pose (QFAAP): TCP (447.2, 43, 780) mm, roll 180 deg, pitch 0, yaw 0
OBSERVATION_TCP = (0.4472, 0.043, 0.780)
OBSERVATION_YAW = 0.0


def _homogeneous(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


#: D435 colour optical frame in the flange frame (xarm_ros2 realsense_d435i mount, sim.md §1.6):
#: origin (0.0675, -0.0325, 0.0237) m; optical z = flange z, image x = flange y, image y = flange -x
CAMERA_IN_FLANGE = _homogeneous(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
                                (0.06746, -0.0325, 0.0237))
#: the D435's housing (a box, axis-aligned with the flange frame): its size (m) and its centre in the camera's
#: optical frame, behind the colour lens so it never occludes its own view
CAMERA_BODY_SIZE = (0.025, 0.090, 0.025)
CAMERA_BODY_CENTRE_IN_CAMERA = (0.0175, 0.0, -0.0135)
#: link 6, the flange disc on the arm side of the mounting plane: radius, length (m) and centre z in the flange frame
FLANGE_DISC = (0.04, 0.02, -0.01)


def camera_body_centre() -> np.ndarray:
    """The camera housing's centre in the flange frame (m)."""
    return CAMERA_IN_FLANGE[:3, :3] @ np.asarray(CAMERA_BODY_CENTRE_IN_CAMERA) + CAMERA_IN_FLANGE[:3, 3]


def tool_down(yaw) -> np.ndarray:
    """The gripper's orientation in the robot base frame for a tool-down grasp turned by ``yaw`` about base z:
    ``Rz(yaw) Rx(pi)`` (gripper z along base -z; its closing axis, gripper y, along ``(sin yaw, -cos yaw, 0)``).
    A scalar gives ``(3, 3)``, an array of yaws ``(..., 3, 3)``."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, s, zero], -1), np.stack([s, -c, zero], -1), np.stack([zero, zero, -one], -1)], -2)
