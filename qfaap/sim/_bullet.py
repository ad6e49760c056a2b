"""Small shared pieces of the simulator: one PyBullet client per object, poses, errors.

Every simulator object (:class:`~qfaap.sim.scene.Scene`, the free gripper of the
labeller) owns its own ``BulletClient`` in ``DIRECT`` mode, so several can live
in one process and nothing depends on PyBullet's global "current client".
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ..errors import QfaapError


class SimError(QfaapError, ValueError):
    """Bad simulator input: an unknown object id, an impossible layout, a bad flag."""


class UnreachableError(SimError):
    """The robot cannot reach a requested pose within tolerance (IK did not converge)."""


# Collision groups (bit masks). The hand is a ghost towards the robot: a pair
# collides only when (groupA & maskB) and (groupB & maskA) are both non-zero.
GROUP_OBJECT = 1 << 0
GROUP_TABLE = 1 << 1
GROUP_HAND = 1 << 2
GROUP_ROBOT = 1 << 3
MASK_ALL = 0xFF
MASK_ROBOT = MASK_ALL & ~GROUP_HAND
MASK_HAND = MASK_ALL & ~GROUP_ROBOT


def connect():
    """A new headless PyBullet client (``DIRECT``), gravity on, 240 Hz."""
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

    client = _quiet(lambda: BulletClient(connection_mode=pybullet.DIRECT))
    client.setGravity(0, 0, -9.81)
    client.setTimeStep(1.0 / 240.0)
    return client


def _quiet(fn):
    """Run ``fn`` with the process's stdout (fd 1) silenced: PyBullet's C code prints on connect."""
    import os
    import sys

    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):
        return fn()
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        return fn()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def pybullet_data_path() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath())


def set_group(client, body: int, group: int, mask: int) -> None:
    """Set one collision group/mask on the base and every link of ``body``."""
    for link in range(-1, client.getNumJoints(body)):
        client.setCollisionFilterGroupMask(body, link, group, mask)


def quat_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) quaternion of a rotation matrix (PyBullet's order)."""
    R = np.asarray(R, dtype=np.float64)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    return tuple(float(v) for v in q)


def matrix_from_quat(q: Sequence[float]) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    """URDF convention: fixed-axis roll, pitch, yaw = Rz(y) Ry(p) Rx(r)."""
    return rot_z(y) @ rot_y(p) @ rot_x(r)


def matrix_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rpy_matrix` (pitch kept in [-pi/2, pi/2])."""
    p = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    if abs(math.cos(p)) > 1e-9:
        r = math.atan2(R[2, 1], R[2, 2])
        y = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything into yaw
        r = 0.0
        y = math.atan2(-R[0, 1], R[1, 1])
    return r, p, y


def tool_down_matrix(yaw: float) -> np.ndarray:
    """Tool pointing down (z along world -z) and turned by ``yaw`` about world z (:func:`qfaap.sim.xarm.tool_down`,
    the policy's one definition of it)."""
    from .xarm import tool_down

    return tool_down(float(yaw))


def homogeneous(R: np.ndarray, t: Iterable[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(list(t), dtype=np.float64)
    return T


def link_pose(client, body: int, link: int) -> np.ndarray:
    """4x4 world pose of a link's URDF frame ([4]/[5] of getLinkState, not the COM)."""
    if link < 0:
        # getBasePositionAndOrientation is the base's inertial frame: undo its local offset
        pos, orn = client.getBasePositionAndOrientation(body)
        dyn = client.getDynamicsInfo(body, -1)
        T_link_com = homogeneous(matrix_from_quat(dyn[4]), dyn[3])
        return homogeneous(matrix_from_quat(orn), pos) @ np.linalg.inv(T_link_com)
    else:
        st = client.getLinkState(body, link, computeForwardKinematics=True)
        pos, orn = st[4], st[5]
    return homogeneous(matrix_from_quat(orn), pos)


def min_distance(client, body_a: int, body_b: int, max_distance: float,
                 link_a: int | None = None) -> float:
    """Smallest signed distance between two bodies (``inf`` when beyond ``max_distance``).

    Uses getClosestPoints, which ignores collision filters, so ghost bodies
    (the hand towards the robot) are measured too.
    """
    kw = {} if link_a is None else {"linkIndexA": link_a}
    pts = client.getClosestPoints(body_a, body_b, max_distance, **kw)
    if not pts:
        return math.inf
    return float(min(pt[8] for pt in pts))
