"""The UF850 arm with the xArm gripper and an eye-in-hand D435, in PyBullet.

The arm's URDF is generated here from UFactory's published joint origins and
limits (sim.md §1.2) with simple capsule/cylinder link geometry and the masses
of UFactory's parameter table. The xArm gripper (links, joints and meshes) is
read at run time from the installed ``pybullet_data`` package and spliced onto
the flange; no third-party mesh is copied. A ``link_tcp`` sits 0.172 m along
the gripper axis, as in xarm_ros2. PyBullet ignores ``<mimic>``, so the five
follower joints of the gripper are tied to ``drive_joint`` by gear
constraints (sim.md §1.5, option 3).
"""

from __future__ import annotations

import math
import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ._bullet import (GROUP_ROBOT, MASK_ROBOT, SimError, UnreachableError, homogeneous, link_pose, matrix_from_quat,
                      matrix_rpy, pybullet_data_path, quat_from_matrix, set_group, tool_down_matrix)
# the robot's constants live once, in xarm.py (the policy's gripper profile reads the same); re-exported here
from .xarm import (CAMERA_IN_FLANGE, FLANGE_DISC, GRIPPER_CLOSED_Q, GRIPPER_MAX_OPENING, LIFT_HEIGHT,  # noqa: F401
                   OBSERVATION_TCP, OBSERVATION_YAW, PREGRASP_HEIGHT, TCP_OFFSET, CAMERA_BODY_SIZE, camera_body_centre)

PI = math.pi
# UF850 joints (xarm_ros2 humble uf850 xacro): name, xyz, rpy, lower, upper, effort, damping, friction.
# Angles are the exact values the xacro rounds (1.5708 -> pi/2) so FK equals the published DH.
UF850_JOINTS: list[tuple[str, tuple[float, float, float], tuple[float, float, float], float, float, float, float, float]] = [
    ("joint1", (0.0, 0.0, 0.364), (0.0, 0.0, 0.0), -2 * PI, 2 * PI, 200.0, 16.6, 9.6),
    ("joint2", (0.0, 0.0, 0.0), (PI / 2, -PI / 2, 0.0), -2.3038, 2.3038, 200.0, 12.5, 12.1),
    ("joint3", (0.39, 0.0, 0.0), (-PI, 0.0, -PI / 2), -4.2237, 0.0611, 90.0, 4.0, 5.5),
    ("joint4", (0.15, 0.426, 0.0), (-PI / 2, 0.0, 0.0), -2 * PI, 2 * PI, 68.0, 3.6, 2.2),
    ("joint5", (0.0, 0.0, 0.0), (-PI / 2, 0.0, 0.0), -2.1642, 2.1642, 19.0, 3.45, 3.2),
    ("joint6", (0.0, -0.09, 0.0), (PI / 2, 0.0, 0.0), -2 * PI, 2 * PI, 19.0, 3.4, 1.1),
]
# Link masses (kg): base from xarm_ros2's inertial file, links 1-6 from UFactory's parameter table.
UF850_MASSES = [2.27, 4.811, 3.166, 2.247, 2.12, 1.346, 0.225]

# Published modified (Craig) DH of the UF850, mm / degrees: theta offset, d, alpha(i-1), a(i-1).
UF850_MDH = [
    (0.0, 364.0, 0.0, 0.0),
    (90.0, 0.0, 90.0, 0.0),
    (90.0, 0.0, 180.0, 390.0),
    (0.0, 426.0, -90.0, 150.0),
    (0.0, 0.0, -90.0, 0.0),
    (0.0, 90.0, 90.0, 0.0),
]


GRIPPER_FOLLOWERS = ("left_finger_joint", "left_inner_knuckle_joint", "right_outer_knuckle_joint",
                     "right_finger_joint", "right_inner_knuckle_joint")
FINGER_LINKS = ("left_finger", "right_finger")


def mdh_forward(q: Sequence[float]) -> np.ndarray:
    """Flange pose (4x4, metres) from the published modified-DH table: an independent FK."""
    T = np.eye(4)
    for (off, d, alpha, a), qi in zip(UF850_MDH, q):
        al, th = math.radians(alpha), math.radians(off) + qi
        ca, sa, ct, st = math.cos(al), math.sin(al), math.cos(th), math.sin(th)
        A = np.array([
            [ct, -st, 0.0, a / 1000.0],
            [st * ca, ct * ca, -sa, -sa * d / 1000.0],
            [st * sa, ct * sa, ca, ca * d / 1000.0],
            [0.0, 0.0, 0.0, 1.0],
        ])
        T = T @ A
    return T


# ---------------------------------------------------------------------------------------------
# URDF text


def _fmt(v: Sequence[float]) -> str:
    return " ".join(f"{x:.9g}" for x in v)


def _segment_rpy(a: np.ndarray, b: np.ndarray) -> tuple[tuple[float, float, float], float]:
    """Origin rpy that turns a cylinder's z axis along a->b, and the segment length."""
    d = b - a
    length = float(np.linalg.norm(d))
    z = d / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    return matrix_rpy(R), length


def _geometry_xml(shapes: list[tuple[str, tuple, tuple, tuple]], rgba: str) -> str:
    """<visual> and <collision> elements for ('cylinder'|'box', xyz, rpy, size) shapes."""
    out = []
    for kind, xyz, rpy, size in shapes:
        if kind == "cylinder":
            geom = f'<cylinder radius="{size[0]:.6g}" length="{size[1]:.6g}"/>'
        else:
            geom = f'<box size="{_fmt(size)}"/>'
        origin = f'<origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>'
        out.append(f'<visual>{origin}<geometry>{geom}</geometry><material name="m{len(out)}"><color rgba="{rgba}"/></material></visual>')
        out.append(f"<collision>{origin}<geometry>{geom}</geometry></collision>")
    return "".join(out)


def _arm_link_shapes() -> list[list[tuple[str, tuple, tuple, tuple]]]:
    """Capsule-like cylinders along each link (from its frame to the next joint) plus joint housings."""
    child_xyz = [np.array(j[1]) for j in UF850_JOINTS[1:]] + [None]
    radii = [0.065, 0.06, 0.05, 0.045, 0.045, 0.04]
    shapes: list[list[tuple]] = []
    # base: pedestal under joint 1
    shapes.append([("cylinder", (0.0, 0.0, 0.135), (0.0, 0.0, 0.0), (0.075, 0.27))])
    for i in range(6):
        r = radii[i]
        link: list[tuple] = [("cylinder", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (r, 2.0 * r))]  # housing on the joint axis
        if i == 0:
            link.append(("cylinder", (0.0, 0.0, -0.047), (0.0, 0.0, 0.0), (r, 0.094)))
        nxt = child_xyz[i]
        if i == 2:   # elbow: offset along x, then the forearm along y
            pts = [np.zeros(3), np.array([0.15, 0.0, 0.0]), nxt]
        elif nxt is not None and np.linalg.norm(nxt) > 1e-6:
            pts = [np.zeros(3), nxt]
        else:
            pts = []
        for a, b in zip(pts[:-1], pts[1:]):
            rpy, length = _segment_rpy(a, b)
            mid = tuple((a + b) / 2)
            link.append(("cylinder", mid, rpy, (r * 0.85, length)))
        if i == 5:   # link 6 is the flange disc alone: the gripper profile measures it (free_gripper_urdf's wrist)
            link = [_flange_disc_shape()]
        shapes.append(link)
    return shapes


def _inertial_xml(mass: float, size: float = 0.08, com: Sequence[float] = (0.0, 0.0, 0.0)) -> str:
    i = mass * size * size / 6.0
    return (f'<inertial><origin xyz="{_fmt(com)}" rpy="0 0 0"/><mass value="{mass:.6g}"/>'
            f'<inertia ixx="{i:.6g}" ixy="0" ixz="0" iyy="{i:.6g}" iyz="0" izz="{i:.6g}"/></inertial>')


def _gripper_elements(mesh_dir: str) -> list[ET.Element]:
    """The xArm gripper's links and joints from pybullet_data, meshes re-pointed at absolute paths."""
    src = pybullet_data_path() / "xarm" / "xarm6_with_gripper.urdf"
    if not src.is_file():
        raise SimError(f"pybullet_data has no xArm gripper model: {src} is missing (reinstall pybullet)")
    root = ET.parse(src).getroot()
    names = {"xarm_gripper_base_link", "left_outer_knuckle", "left_finger", "left_inner_knuckle",
             "right_outer_knuckle", "right_finger", "right_inner_knuckle"}
    keep = []
    for el in root:
        if el.tag == "link" and el.get("name") in names:
            keep.append(el)
        elif (el.tag == "joint" and el.find("child").get("link") in names
              and el.find("parent").get("link") in names):
            keep.append(el)
    for el in keep:
        for mesh in el.iter("mesh"):
            fn = mesh.get("filename", "")
            mesh.set("filename", os.path.join(mesh_dir, os.path.basename(fn)))
        if el.tag == "joint":
            mimic = el.find("mimic")
            if mimic is not None:   # PyBullet ignores it; the gear constraints replace it
                el.remove(mimic)
    if len(keep) != 13:
        raise SimError(f"unexpected xArm gripper model in {src}: found {len(keep)} of 13 links/joints")
    return keep


def _flange_disc_shape() -> tuple[str, tuple, tuple, tuple]:
    radius, length, z = FLANGE_DISC
    return ("cylinder", (0.0, 0.0, z), (0.0, 0.0, 0.0), (radius, length))


def _camera_body_xml(parent: str) -> str:
    """The D435 housing (xarm.py: a box behind the colour lens) fixed to ``parent``, whose frame is the flange's."""
    box = _geometry_xml([("box", tuple(camera_body_centre()), (0.0, 0.0, 0.0), CAMERA_BODY_SIZE)], "0.15 0.15 0.17 1")
    return (f'<link name="camera_body">{_inertial_xml(0.072, 0.03)}{box}</link>'
            f'<joint name="camera_fix" type="fixed"><parent link="{parent}"/><child link="camera_body"/>'
            f'<origin xyz="0 0 0" rpy="0 0 0"/></joint>')


def _tcp_xml() -> str:
    return (f'<link name="link_tcp">{_inertial_xml(0.001, 0.01)}</link>'
            f'<joint name="tcp_fix" type="fixed"><parent link="xarm_gripper_base_link"/><child link="link_tcp"/>'
            f'<origin xyz="0 0 {TCP_OFFSET}" rpy="0 0 0"/></joint>')


def _camera_and_tcp_xml(parent: str) -> str:
    return _camera_body_xml(parent) + _tcp_xml()


def uf850_urdf(with_gripper: bool = True) -> str:
    """URDF text of the UF850 (base frame = world origin), optionally with gripper, camera and TCP."""
    shapes = _arm_link_shapes()
    names = ["link_base"] + [f"link{i}" for i in range(1, 7)]
    parts = ['<?xml version="1.0"?><robot name="uf850">']
    for i, name in enumerate(names):
        com = (0.0, 0.0, 0.135) if i == 0 else (0.0, 0.0, 0.0)
        parts.append(f'<link name="{name}">{_inertial_xml(UF850_MASSES[i], 0.1, com)}'
                     f'{_geometry_xml(shapes[i], "0.92 0.92 0.93 1")}</link>')
    for i, (jname, xyz, rpy, lo, hi, effort, damping, friction) in enumerate(UF850_JOINTS):
        parts.append(
            f'<joint name="{jname}" type="revolute"><parent link="{names[i]}"/><child link="{names[i + 1]}"/>'
            f'<origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/><axis xyz="0 0 1"/>'
            f'<limit lower="{lo:.9g}" upper="{hi:.9g}" effort="{effort:g}" velocity="3.14"/>'
            f'<dynamics damping="{damping:g}" friction="{friction:g}"/></joint>')
    if with_gripper:
        mesh_dir = str(pybullet_data_path() / "xarm" / "xarm_gripper" / "meshes")
        for el in _gripper_elements(mesh_dir):
            parts.append(ET.tostring(el, encoding="unicode"))
        parts.append('<joint name="gripper_fix" type="fixed"><parent link="link6"/>'
                     '<child link="xarm_gripper_base_link"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>')
        parts.append(_camera_and_tcp_xml("link6"))
    parts.append("</robot>")
    return "".join(parts)


#: the links of the robot's end that the free gripper with ``wrist=True`` carries besides the gripper's
WRIST_LINKS = ("camera_body", "link6")


def free_gripper_urdf(wrist: bool = False) -> str:
    """URDF of the xArm gripper alone (base = gripper base link = the flange frame) with a TCP: the labeller's
    free gripper. ``wrist``: also the wrist camera's housing and link 6 (the flange disc) where the arm carries
    them, so the free gripper is the whole robot end below link 5 (the simulator's truth of a grasp)."""
    mesh_dir = str(pybullet_data_path() / "xarm" / "xarm_gripper" / "meshes")
    parts = ['<?xml version="1.0"?><robot name="xarm_gripper">']
    for el in _gripper_elements(mesh_dir):
        parts.append(ET.tostring(el, encoding="unicode"))
    parts.append(_tcp_xml())
    if wrist:
        disc = _geometry_xml([_flange_disc_shape()], "0.92 0.92 0.93 1")
        parts.append(_camera_body_xml("xarm_gripper_base_link"))
        parts.append(f'<link name="link6">{_inertial_xml(0.1, 0.04)}{disc}</link>'
                     '<joint name="flange_fix" type="fixed"><parent link="xarm_gripper_base_link"/>'
                     '<child link="link6"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>')
    parts.append("</robot>")
    return "".join(parts)


def load_urdf_text(client, text: str, **kw) -> int:
    """Load URDF text through a temporary file (loadURDF only reads files)."""
    fd, path = tempfile.mkstemp(suffix=".urdf", prefix="qfaap_")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        body = client.loadURDF(path, **kw)
    finally:
        os.unlink(path)
    if body < 0:
        raise SimError("PyBullet could not load the generated URDF")
    return body


# ---------------------------------------------------------------------------------------------
# Gripper kinematics (sim.md §1.5: opening vs drive angle, measured on the pybullet_data meshes)


def opening_to_q(width: float) -> float:
    """Drive-joint angle (rad) for a finger gap ``width`` (m): 0 rad = open 86.9 mm, 0.85 = closed."""
    w = min(max(float(width), 0.0), 0.0869)
    return float(np.clip(0.842 - 8.47 * w - 13.2 * w * w, 0.0, GRIPPER_CLOSED_Q))


def q_to_opening(q: float) -> float:
    """Inverse of :func:`opening_to_q` (m)."""
    q = float(np.clip(q, 0.0, GRIPPER_CLOSED_Q))
    # solve 13.2 w^2 + 8.47 w + (q - 0.842) = 0 for w >= 0
    c = q - 0.842
    disc = 8.47 ** 2 - 4 * 13.2 * c
    return max(0.0, (-8.47 + math.sqrt(disc)) / (2 * 13.2))


def _in_com_frame(client, body: int, link: int, p_link: np.ndarray) -> np.ndarray:
    """A point given in a link's URDF frame, expressed in its inertial frame (constraint frames use it)."""
    dyn = client.getDynamicsInfo(body, link)
    T = homogeneous(matrix_from_quat(dyn[4]), dyn[3])
    return np.linalg.inv(T)[:3, :3] @ p_link + np.linalg.inv(T)[:3, 3]


class _GearedGripper:
    """Drive joint + five gear-coupled followers; shared by the arm and the free gripper."""

    def __init__(self, client, body: int):
        self.client = client
        self.body = body
        self.joints = {client.getJointInfo(body, j)[1].decode(): j for j in range(client.getNumJoints(body))}
        self.links = {client.getJointInfo(body, j)[12].decode(): j for j in range(client.getNumJoints(body))}
        self.drive = self.joints["drive_joint"]
        self.followers = [self.joints[n] for n in GRIPPER_FOLLOWERS]
        self.finger_links = [self.links[n] for n in FINGER_LINKS]
        self.gripper_links = [self.links[n] for n in ("xarm_gripper_base_link", "left_outer_knuckle", "left_finger",
                                                       "left_inner_knuckle", "right_outer_knuckle", "right_finger",
                                                       "right_inner_knuckle") if n in self.links]
        for j in self.followers:
            client.setJointMotorControl2(body, j, client.VELOCITY_CONTROL, targetVelocity=0, force=0)
            c = client.createConstraint(body, self.drive, body, j, jointType=client.JOINT_GEAR,
                                        jointAxis=[1, 0, 0], parentFramePosition=[0, 0, 0],
                                        childFramePosition=[0, 0, 0])
            client.changeConstraint(c, gearRatio=-1, maxForce=100, erp=0.8)
        # Close each four-bar: the inner knuckle's far end is pinned to its finger (the URDF is an
        # open tree, so without this a blocked finger lets the knuckles fold past it).
        for side, sgn in (("left", 1.0), ("right", -1.0)):
            inner, finger = self.links[f"{side}_inner_knuckle"], self.links[f"{side}_finger"]
            p_inner = np.array([0.0, sgn * 0.035465, 0.042039])   # = the outer knuckle's finger joint offset
            p_finger = np.array([0.0, -sgn * 0.015, 0.015])       # the same point in the finger frame at q = 0
            c = client.createConstraint(body, inner, body, finger, client.JOINT_POINT2POINT, [0, 0, 0],
                                        parentFramePosition=_in_com_frame(client, body, inner, p_inner).tolist(),
                                        childFramePosition=_in_com_frame(client, body, finger, p_finger).tolist())
            client.changeConstraint(c, maxForce=200, erp=0.8)
        for link in self.gripper_links:
            client.changeDynamics(body, link, lateralFriction=1.0, spinningFriction=0.001)

    def reset(self, q: float) -> None:
        """Teleport all six gripper joints to ``q`` (exact parallel kinematics, no forces)."""
        self.client.resetJointState(self.body, self.drive, q)
        for j in self.followers:
            self.client.resetJointState(self.body, j, q)
        self.hold(q)

    def reset_opening(self, width: float) -> None:
        self.reset(opening_to_q(width))

    def hold(self, q: float, force: float = 50.0) -> None:
        self.client.setJointMotorControl2(self.body, self.drive, self.client.POSITION_CONTROL,
                                          targetPosition=q, force=force, maxVelocity=2.0)

    def close(self, force: float = 4.0) -> None:
        self.hold(GRIPPER_CLOSED_Q, force)

    def q(self) -> float:
        return float(self.client.getJointState(self.body, self.drive)[0])

    def opening(self) -> float:
        return q_to_opening(self.q())

    def fingers_touch(self, body: int) -> tuple[bool, bool]:
        """Whether the left and the right finger are in contact with ``body`` (after a step)."""
        out = []
        for link in self.finger_links:
            out.append(bool(self.client.getContactPoints(self.body, body, linkIndexA=link)))
        return out[0], out[1]


# ---------------------------------------------------------------------------------------------
# The arm


@dataclass
class GraspResult:
    """What happened when a grasp was executed."""
    lifted: bool                   # the object rose by more than ``lift_success`` and is held
    object_rise: float             # m, object z after lifting minus before
    reached: bool                  # every pose along the way was reachable
    contacts: list[dict] = field(default_factory=list)  # robot-hand contacts (see Robot.hand_contacts)
    min_hand_distance: float = math.inf                  # m, smallest robot-hand distance seen
    steps: int = 0


class Robot:
    """The UF850 + xArm gripper + eye-in-hand camera, loaded into an existing client.

    Joint values are radians; poses are in the world frame, which is the robot
    base frame (base at the origin).
    """

    def __init__(self, client, base_position: Sequence[float] = (0.0, 0.0, 0.0)):
        self.client = client
        self.body = load_urdf_text(client, uf850_urdf(), basePosition=list(base_position), useFixedBase=True,
                                   flags=client.URDF_USE_INERTIA_FROM_FILE)
        n = client.getNumJoints(self.body)
        info = [client.getJointInfo(self.body, j) for j in range(n)]
        self.joint_index = {i[1].decode(): i[0] for i in info}
        self.link_index = {i[12].decode(): i[0] for i in info}
        self.link_names = {v: k for k, v in self.link_index.items()}
        self.link_names[-1] = "link_base"
        self.arm_joints = [self.joint_index[f"joint{i}"] for i in range(1, 7)]
        self.lower = np.array([UF850_JOINTS[i][3] for i in range(6)])
        self.upper = np.array([UF850_JOINTS[i][4] for i in range(6)])
        self.efforts = [UF850_JOINTS[i][5] for i in range(6)]
        self.movable = [i[0] for i in info if i[2] != client.JOINT_FIXED]
        self.flange = self.link_index["link6"]
        self.tcp = self.link_index["link_tcp"]
        self.gripper = _GearedGripper(client, self.body)
        set_group(client, self.body, GROUP_ROBOT, MASK_ROBOT)
        # Joint damping of the URDF makes position control sluggish; the motors do the work.
        for j in self.arm_joints:
            client.changeDynamics(self.body, j, linearDamping=0, angularDamping=0, jointDamping=0.5)
        self.reset_joints(self.home_q())
        self.gripper.reset(0.0)

    # -- joint space
    @staticmethod
    def home_q() -> np.ndarray:
        """The joints of the observation pose (tool down, elbow up): the default IK seed."""
        return np.array([0.096, -0.305, -2.281, 0.0, -1.977, 0.096])

    def joints(self) -> np.ndarray:
        return np.array([self.client.getJointState(self.body, j)[0] for j in self.arm_joints])

    def reset_joints(self, q: Sequence[float]) -> None:
        for j, v in zip(self.arm_joints, q):
            self.client.resetJointState(self.body, j, float(v))
        self.client.setJointMotorControlArray(self.body, self.arm_joints, self.client.POSITION_CONTROL,
                                              targetPositions=list(map(float, q)), forces=self.efforts)

    # -- kinematics
    def flange_pose(self) -> np.ndarray:
        return link_pose(self.client, self.body, self.flange)

    def tcp_pose(self) -> np.ndarray:
        return link_pose(self.client, self.body, self.tcp)

    def camera_pose(self) -> np.ndarray:
        """World pose of the D435 colour optical frame (z forward, x right, y down in the image)."""
        return self.flange_pose() @ CAMERA_IN_FLANGE

    def fk(self, q: Sequence[float]) -> np.ndarray:
        """TCP pose for joint values ``q`` (the robot is put back where it was)."""
        saved = self.joints()
        for j, v in zip(self.arm_joints, q):
            self.client.resetJointState(self.body, j, float(v))
        T = self.tcp_pose()
        for j, v in zip(self.arm_joints, saved):
            self.client.resetJointState(self.body, j, float(v))
        return T

    def ik(self, position: Sequence[float], yaw: float = 0.0, *, seed: Sequence[float] | None = None,
           tol_pos: float = 5e-4, tol_rot: float = math.radians(0.5)) -> np.ndarray:
        """Joint values that put the TCP at ``position`` with the tool pointing down, turned by ``yaw``.

        PyBullet's IK fails silently with a best effort, so the answer is checked
        with forward kinematics and the joint limits; an unreachable pose raises
        :class:`UnreachableError`. Several seeds are tried (``seed``, the
        current joints, the home pose); the solution closest to the first seed wins.
        """
        target = np.asarray(position, dtype=np.float64)
        R_target = tool_down_matrix(yaw)
        orn = quat_from_matrix(R_target)
        saved = self.joints()
        seeds = [np.asarray(seed, dtype=np.float64)] if seed is not None else []
        seeds += [saved, self.home_q()]
        best, best_err = None, (math.inf, math.inf)
        ref = seeds[0]
        try:
            for s in seeds:
                q = np.asarray(s, dtype=np.float64)
                for _ in range(6):
                    for j, v in zip(self.arm_joints, q):
                        self.client.resetJointState(self.body, j, float(v))
                    sol = self.client.calculateInverseKinematics(self.body, self.tcp, target.tolist(), orn,
                                                                 maxNumIterations=200, residualThreshold=1e-7)
                    q = self._wrap(np.asarray(sol[:6], dtype=np.float64), ref)
                    for j, v in zip(self.arm_joints, q):
                        self.client.resetJointState(self.body, j, float(v))
                    T = self.tcp_pose()
                    ep = float(np.linalg.norm(T[:3, 3] - target))
                    er = _rot_angle(T[:3, :3].T @ R_target)
                    if ep < tol_pos * 0.1 and er < tol_rot * 0.1:
                        break
                inside = bool(np.all(q >= self.lower - 1e-6) and np.all(q <= self.upper + 1e-6))
                if inside and ep <= tol_pos and er <= tol_rot:
                    dist = float(np.linalg.norm(q - ref))
                    if best is None or dist < best_err[1]:
                        best, best_err = q, (ep, dist)
                    if s is seeds[0]:
                        break
        finally:
            for j, v in zip(self.arm_joints, saved):
                self.client.resetJointState(self.body, j, float(v))
        if best is None:
            raise UnreachableError(
                f"robot pose unreachable: TCP at ({target[0]:.3f}, {target[1]:.3f}, {target[2]:.3f}) m, "
                f"yaw {math.degrees(yaw):.1f} deg (IK error {ep * 1000:.1f} mm / {math.degrees(er):.2f} deg)")
        return best

    def _wrap(self, q: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """Put each joint within its limits and, for +-2pi joints, nearest to ``ref``."""
        q = q.copy()
        for i in range(6):
            span = self.upper[i] - self.lower[i]
            if span >= 2 * PI:
                q[i] = ref[i] + ((q[i] - ref[i] + PI) % (2 * PI)) - PI
                while q[i] > self.upper[i]:
                    q[i] -= 2 * PI
                while q[i] < self.lower[i]:
                    q[i] += 2 * PI
        return q

    # -- motion
    def move_to_observation(self) -> np.ndarray:
        """Teleport to the observation pose (used before rendering) and return its joints."""
        q = self.ik(OBSERVATION_TCP, OBSERVATION_YAW, seed=self.home_q())
        self.reset_joints(q)
        return q

    def move_line(self, position: Sequence[float], yaw: float, *, step: float = 0.005, settle_steps: int = 60,
                  on_step: Callable[[], None] | None = None, steps_per_waypoint: int = 6) -> int:
        """Drive the TCP along a straight line to ``position`` with position control; return the steps taken.

        Waypoints every ``step`` metres are solved by IK (each seeded from the
        previous); any unreachable waypoint raises before the arm moves.
        """
        start = self.tcp_pose()[:3, 3]
        goal = np.asarray(position, dtype=np.float64)
        n = max(1, int(math.ceil(np.linalg.norm(goal - start) / step)))
        qs, q = [], self.joints()
        for k in range(1, n + 1):
            q = self.ik(start + (goal - start) * k / n, yaw, seed=q)
            qs.append(q)
        steps = 0
        for k, q in enumerate(qs):
            self.client.setJointMotorControlArray(self.body, self.arm_joints, self.client.POSITION_CONTROL,
                                                  targetPositions=q.tolist(), forces=self.efforts,
                                                  positionGains=[0.3] * 6)
            extra = settle_steps if k == len(qs) - 1 else 0
            for _ in range(steps_per_waypoint + extra):
                self.client.stepSimulation()
                steps += 1
                if on_step is not None:
                    on_step()
        return steps

    def hand_contacts(self, hand_body: int, margin: float = 0.0) -> list[dict]:
        """Robot-hand pairs closer than ``margin`` (m), via getClosestPoints (which sees ghost bodies)."""
        pts = self.client.getClosestPoints(self.body, hand_body, margin)
        return [{"robot_link": self.link_names.get(pt[3], str(pt[3])), "hand_link": int(pt[4]),
                 "distance": float(pt[8])} for pt in pts]

    def execute_grasp(self, position: Sequence[float], yaw: float, opening: float, object_body: int, *,
                      pregrasp_height: float = PREGRASP_HEIGHT, lift_height: float = LIFT_HEIGHT, lift_success: float = 0.05,
                      hand_body: int | None = None, hand_margin: float = 0.0) -> GraspResult:
        """Pre-grasp above, descend, close, lift; report whether ``object_body`` was lifted.

        ``position`` is the TCP target (world, m), ``yaw`` the gripper yaw about
        world z, ``opening`` the finger gap before closing (m, clipped to the
        stroke). When ``hand_body`` is given, every simulation step records the
        robot-hand pairs closer than ``hand_margin`` (the hand is a ghost
        towards the robot, so contacts never deflect the arm).
        """
        client = self.client
        target = np.asarray(position, dtype=np.float64)
        contacts: list[dict] = []
        closest = [math.inf]
        seen: set[tuple[str, int]] = set()
        steps = [0]

        def monitor() -> None:
            if hand_body is None:
                return
            pts = client.getClosestPoints(self.body, hand_body, max(hand_margin, 0.05))
            for pt in pts:
                closest[0] = min(closest[0], float(pt[8]))
                if pt[8] <= hand_margin:
                    key = (self.link_names.get(pt[3], str(pt[3])), int(pt[4]))
                    if key not in seen:
                        seen.add(key)
                        contacts.append({"robot_link": key[0], "hand_link": key[1], "distance": float(pt[8]),
                                         "step": steps[0]})

        def on_step() -> None:
            steps[0] += 1
            monitor()

        z0 = client.getBasePositionAndOrientation(object_body)[0][2]
        above = target + np.array([0.0, 0.0, pregrasp_height])
        try:
            q_above = self.ik(above, yaw, seed=self.joints())
            self.ik(target, yaw, seed=q_above)   # fail early if the grasp itself is out of reach
        except UnreachableError:
            return GraspResult(False, 0.0, False, contacts, closest[0], steps[0])
        self.gripper.hold(opening_to_q(min(opening, GRIPPER_MAX_OPENING)))
        try:
            self.move_line(above, yaw, step=0.02, on_step=on_step, steps_per_waypoint=8, settle_steps=120)
            self.move_line(target, yaw, on_step=on_step)
            self.gripper.close()
            for _ in range(150):
                client.stepSimulation()
                on_step()
            self.move_line(target + np.array([0.0, 0.0, lift_height]), yaw, on_step=on_step, settle_steps=60)
        except UnreachableError:
            return GraspResult(False, 0.0, False, contacts, closest[0], steps[0])
        z1 = client.getBasePositionAndOrientation(object_body)[0][2]
        left, right = self.gripper.fingers_touch(object_body)
        rise = z1 - z0
        return GraspResult(bool(rise > lift_success and (left or right)), float(rise), True, contacts,
                           closest[0], steps[0])


def _rot_angle(R: np.ndarray) -> float:
    return float(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))))


class FreeGripper:
    """The xArm gripper alone, held by a world constraint: the labeller's physics check.

    It needs no IK and no arm, so it can try every labelled rectangle quickly;
    it is removed from the scene after each trial (``try_grasp`` leaves the
    scene's objects where the trial put them, so call it on a saved state).
    ``wrist``: with the wrist camera's housing and link 6 (:func:`free_gripper_urdf`), the simulator's truth
    of what a grasp brings near the hand.
    """

    def __init__(self, client, wrist: bool = False):
        self.client = client
        self.body = load_urdf_text(client, free_gripper_urdf(wrist), basePosition=[0, 0, 5.0],
                                   flags=client.URDF_USE_INERTIA_FROM_FILE)
        self.gripper = _GearedGripper(client, self.body)
        set_group(client, self.body, GROUP_ROBOT, MASK_ROBOT)
        # PyBullet's base frame is the principal inertial frame (rotated when the URDF inertia has
        # off-diagonal terms); the constraint pivot and teleports are expressed in the link frame.
        dyn = client.getDynamicsInfo(self.body, -1)
        self.T_link_com = homogeneous(matrix_from_quat(dyn[4]), dyn[3])
        T_com_link = np.linalg.inv(self.T_link_com)
        self.constraint = client.createConstraint(self.body, -1, -1, -1, client.JOINT_FIXED, [0, 0, 0],
                                                  parentFramePosition=T_com_link[:3, 3].tolist(),
                                                  childFramePosition=[0, 0, 5.0],
                                                  parentFrameOrientation=quat_from_matrix(T_com_link[:3, :3]))

    def remove(self) -> None:
        self.client.removeConstraint(self.constraint)
        self.client.removeBody(self.body)

    def _base_pose(self, tcp: np.ndarray, yaw: float) -> tuple[np.ndarray, tuple]:
        R = tool_down_matrix(yaw)
        return tcp - R @ np.array([0.0, 0.0, TCP_OFFSET]), quat_from_matrix(R)

    def teleport(self, tcp: Sequence[float], yaw: float) -> None:
        pos, orn = self._base_pose(np.asarray(tcp, dtype=np.float64), yaw)
        T_com = homogeneous(matrix_from_quat(orn), pos) @ self.T_link_com
        self.client.resetBasePositionAndOrientation(self.body, T_com[:3, 3].tolist(),
                                                    quat_from_matrix(T_com[:3, :3]))
        self.client.changeConstraint(self.constraint, jointChildPivot=pos.tolist(),
                                     jointChildFrameOrientation=orn, maxForce=300)

    def move(self, tcp: Sequence[float], yaw: float, speed: float = 0.15, settle: int = 30) -> None:
        """Drive the constraint along a line to the TCP target at ``speed`` m/s."""
        start = self.tcp_position()
        goal = np.asarray(tcp, dtype=np.float64)
        n = max(1, int(np.linalg.norm(goal - start) / (speed / 240.0)))
        for k in range(1, n + settle + 1):
            p = start + (goal - start) * min(1.0, k / n)
            pos, orn = self._base_pose(p, yaw)
            self.client.changeConstraint(self.constraint, jointChildPivot=pos.tolist(),
                                         jointChildFrameOrientation=orn, maxForce=300)
            self.client.stepSimulation()

    def tcp_position(self) -> np.ndarray:
        return link_pose(self.client, self.body, self.gripper.links["link_tcp"])[:3, 3]

    def try_grasp(self, tcp: Sequence[float], yaw: float, opening: float, object_body: int, *,
                  pregrasp_height: float = 0.05, lift_height: float = 0.08, lift_success: float = 0.04,
                  speed: float = 0.3) -> bool:
        """Open, descend from above to ``tcp``, close, lift; True if ``object_body`` rose and is held.

        Faster than the arm (no IK, 0.3 m/s) because it runs once per labelled rectangle.
        """
        client = self.client
        tcp = np.asarray(tcp, dtype=np.float64)
        z0 = client.getBasePositionAndOrientation(object_body)[0][2]
        self.gripper.reset_opening(min(opening, GRIPPER_MAX_OPENING))
        self.teleport(tcp + np.array([0.0, 0.0, pregrasp_height]), yaw)
        self.move(tcp, yaw, speed=speed, settle=10)
        self.gripper.close()
        for _ in range(90):
            client.stepSimulation()
        self.move(tcp + np.array([0.0, 0.0, lift_height]), yaw, speed=speed, settle=30)
        z1 = client.getBasePositionAndOrientation(object_body)[0][2]
        left, right = self.gripper.fingers_touch(object_body)
        return bool(z1 - z0 > lift_success and (left or right))


def approach_path(tcp: Sequence[float], pregrasp_height: float = PREGRASP_HEIGHT, step: float = 0.005) -> np.ndarray:
    """The TCP positions of a grasp's approach: the straight descent from the pre-grasp pose ``pregrasp_height``
    above ``tcp`` (as :meth:`Robot.execute_grasp` takes it) down to ``tcp``, both ends included, at most
    ``step`` apart; shape (n, 3), the pre-grasp pose first."""
    if not step > 0:
        raise SimError(f"approach step must be > 0 m, got {step}")
    if not pregrasp_height >= 0:
        raise SimError(f"pre-grasp height must be >= 0 m, got {pregrasp_height}")
    tcp = np.asarray(tcp, dtype=np.float64)
    n = max(1, int(math.ceil(pregrasp_height / step - 1e-9)))
    heights = pregrasp_height * (1.0 - np.arange(n + 1) / n)
    return tcp[None, :] + heights[:, None] * np.array([0.0, 0.0, 1.0])


def closing_path(opening: float, steps: int = 8) -> np.ndarray:
    """The drive-joint angles of the closing sweep from ``opening`` (m, clipped to the stroke) to fully closed,
    both ends included (``steps`` + 1 values): the fingertips swing down and in as the gripper closes."""
    q0 = opening_to_q(min(float(opening), GRIPPER_MAX_OPENING))
    return np.linspace(q0, GRIPPER_CLOSED_Q, max(int(steps), 1) + 1)


def gripper_hand_distance(client, hand_body: int, tcp: Sequence[float], yaw: float, opening: float, *,
                          pregrasp_height: float = PREGRASP_HEIGHT, step: float = 0.005,
                          gripper: "FreeGripper | None" = None, max_distance: float = 1.0,
                          closing: bool = False, lift_height: float = 0.0) -> float:
    """The simulator's smallest 3D distance (m) from the free gripper's collision shapes to the hand's on a grasp.

    A free gripper (:class:`FreeGripper`; ``gripper``, or one loaded here and
    removed again) is teleported, without a physics step, to every pose of
    :func:`approach_path` (the descent from ``pregrasp_height`` above the TCP
    target ``tcp`` to it, at most ``step`` apart) with the tool down, turned
    by ``yaw``, and its fingers held at ``opening`` (m, clipped to
    :data:`GRIPPER_MAX_OPENING`: the stroke the robot opens to before the
    descent). ``closing``: then, at the TCP target, every angle of
    :func:`closing_path` (the fingers closed right through, whatever they would
    hold); ``lift_height`` > 0: then the closed gripper raised that far, at
    most ``step`` apart. At each pose ``getClosestPoints`` (which ignores
    collision filters, so it sees the ghost hand) gives the distance between
    every link of the free gripper (with ``FreeGripper(wrist=True)`` also the
    camera housing and link 6) and every hand link; the minimum over the poses
    is returned, negative where they overlap, and ``max_distance`` when nothing
    of the hand is that close (a lower bound then). Nothing else in the scene
    moves; with a ``gripper`` of the caller it is left at the grasp pose with
    its fingers at ``opening`` (whatever the sweep did).
    """
    return float(gripper_body_distances(client, [hand_body], tcp, yaw, opening, pregrasp_height=pregrasp_height,
                                        step=step, gripper=gripper, max_distance=max_distance, closing=closing,
                                        lift_height=lift_height)[0])


def _sweep_poses(tcp: np.ndarray, opening: float, pregrasp_height: float, step: float, closing: bool,
                 lift_height: float) -> list[tuple[np.ndarray, float]]:
    """(TCP, drive-joint angle) of every pose of a grasp's sweep (see :func:`gripper_hand_distance`)."""
    q_open = opening_to_q(min(float(opening), GRIPPER_MAX_OPENING))
    poses = [(p, q_open) for p in approach_path(tcp, pregrasp_height, step)]
    if closing:
        poses += [(tcp, q) for q in closing_path(opening)[1:]]
    if lift_height > 0:
        q_closed = GRIPPER_CLOSED_Q if closing else q_open
        poses += [(p, q_closed) for p in approach_path(tcp, lift_height, step)[::-1][1:]]
    return poses


def gripper_body_distances(client, bodies: Sequence[int], tcp: Sequence[float], yaw: float, opening: float, *,
                           pregrasp_height: float = PREGRASP_HEIGHT, step: float = 0.005,
                           gripper: "FreeGripper | None" = None, max_distance: float = 1.0,
                           closing: bool = False, lift_height: float = 0.0) -> np.ndarray:
    """:func:`gripper_hand_distance` to each of ``bodies`` at once: ``(len(bodies),)`` (m), the sweep made once."""
    own = gripper is None
    if own:
        gripper = FreeGripper(client)
    tcp = np.asarray(tcp, dtype=np.float64)
    best = np.full(len(bodies), float(max_distance))
    try:
        for p, q in _sweep_poses(tcp, opening, pregrasp_height, step, closing, lift_height):
            gripper.gripper.reset(float(q))
            gripper.teleport(p, yaw)
            for i, body in enumerate(bodies):
                for pt in client.getClosestPoints(gripper.body, body, float(max_distance)):
                    best[i] = min(best[i], float(pt[8]))
        return best
    finally:
        if own:
            gripper.remove()
        else:
            gripper.gripper.reset(opening_to_q(min(float(opening), GRIPPER_MAX_OPENING)))
            gripper.teleport(tcp, yaw)
