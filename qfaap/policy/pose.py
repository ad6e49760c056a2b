"""The pose a grasp sends the robot to (paper Eq. 15-17), once, for the 3D check and for the robot alike.

An image grasp ``[x, y, angle, opening_px, ...]`` and the depth at its centre give the TCP target: the
seen surface point (Eq. 15) plus ``grasp_depth`` along the tool axis, no lower than ``min_tcp_height`` in
the robot base frame (Eq. 16, ``T_base_cam``); the gripper tool-down, turned by the yaw that puts its
closing axis along the grasp's closing direction (Eq. 17), folded into [-pi/2, pi/2) as
:meth:`qfaap.sim.camera.Camera.grasp_to_world` folds it; and the commanded opening from the seen width.
:func:`grasp_poses` computes all of it vectorised; :meth:`GraspPoses.turned` is the same grasp with the
gripper turned half a turn about its tool axis (the fingers land on the same two sides, the wrist camera
on the other), which the policy may take when only that one keeps the camera off the hand. The policy's
3D check (:mod:`qfaap.policy.gripper`) and the robot grasp it reports (:func:`robot_grasp`) both read
these poses, so what is checked is what the robot executes (``tests/test_pose.py``).

Without ``T_base_cam`` the camera is taken to look straight down at a base frame whose x is the image's x
and whose z points back at the camera (``STRAIGHT_DOWN``); the TCP and the yaw are then in that frame's
terms, the position stays in the camera frame. For a camera that does not look straight down and whose
pose is not known, :func:`camera_pose_from_plane` builds ``T_base_cam`` from the table plane fitted to the
depth (``qfaap run-frames --camera-pose table``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..sim.camera import Intrinsics
from ..sim.xarm import tool_down

#: a camera looking straight down: base x = image x, base y = -image y, base z = back towards the camera
STRAIGHT_DOWN = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class GraspPoses:
    """``K`` grasp poses in the camera's optical frame (m): ``tcp (K, 3)``, the gripper's x, y, z axes as the
    columns of ``axes (K, 3, 3)``, the ``yaw (K,)`` about base z the robot is sent (rad), the commanded
    ``opening_mm (K,)``, ``depth (K,)`` (the seen surface's z-depth at the centre) and ``ok (K,)`` (False: no
    valid depth at the centre, nothing else is meaningful)."""

    tcp: np.ndarray
    axes: np.ndarray
    yaw: np.ndarray
    opening_mm: np.ndarray
    depth: np.ndarray
    ok: np.ndarray

    def __len__(self) -> int:
        return len(self.tcp)

    def take(self, index) -> "GraspPoses":
        """The poses at ``index`` (an int array or a boolean mask)."""
        return GraspPoses(self.tcp[index], self.axes[index], self.yaw[index], self.opening_mm[index],
                          self.depth[index], self.ok[index])

    def turned(self) -> "GraspPoses":
        """The same grasps with the gripper turned by pi about its tool axis (x and y negated, yaw + pi)."""
        axes = self.axes.copy()
        axes[:, :, :2] *= -1.0
        return GraspPoses(self.tcp, axes, self.yaw + np.pi, self.opening_mm, self.depth, self.ok)


def base_rotation(T_base_cam: np.ndarray | None) -> np.ndarray:
    """The rotation from the camera's optical frame into the robot base frame (:data:`STRAIGHT_DOWN` without one)."""
    T = STRAIGHT_DOWN if T_base_cam is None else np.asarray(T_base_cam, dtype=np.float64)
    return T[:3, :3]


def folded_yaw(angle: np.ndarray, R_base_cam: np.ndarray) -> np.ndarray:
    """The tool-down yaw whose closing axis lies along the image grasp angle's closing direction ``(cos a, -sin a)``,
    folded into [-pi/2, pi/2) (the fingers are symmetric): as :meth:`Camera.grasp_to_world`."""
    a = np.asarray(angle, dtype=np.float64)
    d = np.stack([np.cos(a), -np.sin(a), np.zeros_like(a)], axis=-1) @ R_base_cam.T
    yaw = np.arctan2(d[..., 1], d[..., 0]) - np.pi / 2
    return (yaw + np.pi / 2) % np.pi - np.pi / 2


def gripper_axes(yaw: np.ndarray, R_base_cam: np.ndarray) -> np.ndarray:
    """``(K, 3, 3)``: the tool-down gripper's axes (columns) at each base-frame ``yaw``, in the camera frame."""
    return R_base_cam.T @ tool_down(np.atleast_1d(yaw))


def grasp_poses(grasps: np.ndarray, intr: Intrinsics, *, grasp_depth: float,
                stroke: Callable[[np.ndarray], np.ndarray], depth_at: Callable[[int, int], float | None],
                T_base_cam: np.ndarray | None = None, min_tcp_height: float | None = None) -> GraspPoses:
    """The poses of image grasps ``(K, >=4)`` (see the module docstring).

    ``depth_at(row, col)`` gives the surface depth at a centre (None: no valid depth there, ``ok`` False);
    ``stroke`` maps the seen width (m) to the commanded opening (m).
    """
    grasps = np.asarray(grasps, dtype=np.float64)
    grasps = grasps.reshape(0, 4) if grasps.size == 0 else np.atleast_2d(grasps)
    k = len(grasps)
    R = base_rotation(T_base_cam)
    z = np.zeros(k)
    ok = np.zeros(k, dtype=bool)
    for i, (x, y) in enumerate(grasps[:, :2]):
        d = depth_at(int(round(y)), int(round(x)))
        if d is not None:
            z[i], ok[i] = d, True
    surface = np.stack([(grasps[:, 0] - intr.cx) / intr.fx * z, (grasps[:, 1] - intr.cy) / intr.fy * z, z], axis=1)
    yaw = folded_yaw(grasps[:, 2], R)
    axes = gripper_axes(yaw, R)
    tcp = surface + grasp_depth * axes[:, :, 2]   # along the tool axis, away from the camera
    if T_base_cam is not None and min_tcp_height is not None and k:
        T = np.asarray(T_base_cam, dtype=np.float64)
        base = tcp @ T[:3, :3].T + T[:3, 3]
        base[:, 2] = np.maximum(base[:, 2], min_tcp_height)
        tcp = (base - T[:3, 3]) @ T[:3, :3]
    opening = 1000.0 * np.asarray(stroke(grasps[:, 3] * z / intr.fx), dtype=np.float64)
    return GraspPoses(tcp, axes, yaw, np.where(ok, opening, 0.0), z, ok)


def camera_pose_from_plane(plane) -> np.ndarray:
    """``T_base_cam`` of a base frame on a table seen by a camera that need not look straight down.

    ``plane`` is a :class:`qfaap.policy.tabletop.Plane` in the camera's optical frame (normal towards the
    camera). Base z is the table's normal, so a tool-down gripper approaches along it; base x is the image's
    x (the camera's x axis) projected on the table, y completes a right-handed frame; the origin is the
    camera's foot on the table, so a point's base z is its height above the table. A camera looking
    straight down gives :data:`STRAIGHT_DOWN`'s rotation.
    """
    n = np.asarray(plane.normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    x = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(x) < 1e-6:   # the image's x stands along the normal: take the image's y instead
        x = np.array([0.0, 1.0, 0.0]) - n[1] * n
    x = x / np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(n, x), n])   # rows: the base axes in camera coordinates
    T[2, 3] = float(plane.offset)                  # the camera stands offset above the table
    return T
