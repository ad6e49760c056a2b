"""The synthetic human hand: an articulated hand and forearm as one PyBullet multibody.

A static base (the palm box) carries 16 links on fixed joints: 15 phalanx
capsules (4 fingers x 3 and a 3-segment thumb) and a forearm capsule that
rises away from the wrist, so the arm enters the image from its border. One
link per segment avoids PyBullet's 16-shape limit on compound shapes and gives
a per-segment label in the segmentation buffer (sim.md §3).

The posture is computed by forward kinematics here and frozen into the link
frames; a new posture means a new body (creation takes ~20 ms). The hand is a
physics ghost towards the robot (collision groups) but solid for objects;
robot-hand contact is measured with getClosestPoints, which ignores filters.

Hand frame: x towards the fingers, y lateral (thumb on +y for a right hand),
z out of the back of the hand.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np

from ._bullet import GROUP_HAND, MASK_HAND, SimError, min_distance, quat_from_matrix, rot_x, rot_y, rot_z, set_group

Posture = Literal["open", "relaxed", "pointing", "pinch", "fist"]
POSTURES: tuple[str, ...] = ("open", "relaxed", "pointing", "pinch", "fist")

# Skin tones (RGB in [0, 1], light to dark), sim.md §3.2.
SKIN_TONES: tuple[tuple[float, float, float], ...] = (
    (0.96, 0.80, 0.69), (0.89, 0.67, 0.53), (0.78, 0.57, 0.44), (0.55, 0.38, 0.26), (0.36, 0.24, 0.16))

PALM_HALF = (0.045, 0.0425, 0.012)
# finger: name, MCP position on the palm (x, y), segment lengths (m), proximal radius (m)
FINGERS = (
    ("index", (0.045, 0.029), (0.042, 0.025, 0.020), 0.0088),
    ("middle", (0.047, 0.009), (0.046, 0.028, 0.021), 0.0092),
    ("ring", (0.045, -0.011), (0.043, 0.026, 0.020), 0.0088),
    ("little", (0.040, -0.030), (0.034, 0.020, 0.018), 0.0080),
)
THUMB = ("thumb", (-0.015, 0.040), (0.040, 0.032, 0.027), 0.0105)
FOREARM_RADIUS, FOREARM_LENGTH = 0.030, 0.22
LINK_NAMES: tuple[str, ...] = tuple(
    f"{name}_{seg}" for name in ("index", "middle", "ring", "little", "thumb") for seg in ("prox", "mid", "dist")
) + ("forearm",)


@dataclass
class HandPose:
    """Joint angles of one posture (rad): per finger (abduction, MCP, PIP, DIP), thumb, forearm pitch."""
    fingers: dict[str, tuple[float, float, float, float]]
    thumb: tuple[float, float, float, float]   # (spread about z, out-of-plane, MCP, IP)
    forearm_pitch: float


def sample_posture(name: Posture, rng: np.random.Generator) -> HandPose:
    """Angles of posture ``name`` with per-joint noise, clipped to anatomical ranges."""
    if name not in POSTURES:
        raise SimError(f"unknown hand posture {name!r}: use {', '.join(POSTURES)}")
    base = {
        "open": (0.05, 0.05, 0.03),
        "relaxed": (0.40, 0.50, 0.30),
        "fist": (1.45, 1.65, 1.00),
    }
    spread = {"index": 0.12, "middle": 0.03, "ring": -0.06, "little": -0.14}
    fingers = {}
    for fname, _, _, _ in FINGERS:
        if name == "pointing":
            m = (0.05, 0.08, 0.05) if fname == "index" else base["fist"]
        elif name == "pinch":
            m = (0.65, 0.75, 0.45) if fname == "index" else base["relaxed"]
        else:
            m = base[name]
        noise = rng.normal(0.0, 0.08, size=3)
        mcp, pip, dip = np.clip(np.array(m) + noise, [-0.1, 0.0, 0.0], [1.6, 1.8, 1.2])
        abd = spread[fname] * (1.6 if name == "open" else 0.7) + rng.normal(0.0, 0.03)
        fingers[fname] = (float(abd), float(mcp), float(pip), float(dip))
    thumb_m = {"open": (0.9, 0.25, 0.05, 0.05), "relaxed": (0.6, 0.45, 0.3, 0.3), "pointing": (0.2, 0.9, 0.6, 0.6),
               "pinch": (0.35, 0.95, 0.35, 0.35), "fist": (0.1, 1.0, 0.8, 0.7)}[name]
    thumb = tuple(float(v) for v in np.clip(np.array(thumb_m) + rng.normal(0.0, 0.06, size=4), 0.0, 1.5))
    return HandPose(fingers, thumb, float(rng.uniform(math.radians(6), math.radians(22))))


def _segments(pose: HandPose) -> list[tuple[np.ndarray, np.ndarray, float, float]]:
    """(midpoint, rotation with z along the segment, length, radius) of the 15 phalanges and the forearm."""
    out = []
    to_z = rot_y(math.pi / 2)   # capsules lie along their local z; segments along the chain's x
    for fname, (mx, my), lengths, r0 in FINGERS:
        abd, mcp, pip, dip = pose.fingers[fname]
        p = np.array([mx, my, 0.0])
        R = rot_z(abd)
        for k, (L, flex) in enumerate(zip(lengths, (mcp, pip, dip))):
            R = R @ rot_y(flex)
            r = r0 * (1.0 - 0.075 * k)
            d = R[:, 0]
            out.append((p + d * L / 2, R @ to_z, L, r))
            p = p + d * L
    spread, out_of_plane, mcp, ip = pose.thumb
    tx, ty = THUMB[1]
    p = np.array([tx, ty, -0.004])
    # The thumb leaves the palm at ~45 deg towards the fingers, turned out of the palm plane,
    # and flexes across the palm (about its own axis tilted by the spread).
    R = rot_z(0.55 + spread * 0.5) @ rot_x(-0.6 - 0.4 * out_of_plane) @ rot_y(0.25 * out_of_plane)
    for k, (L, flex) in enumerate(zip(THUMB[2], (0.0, mcp, ip))):
        R = R @ rot_y(flex)
        r = THUMB[3] * (1.0 - 0.08 * k)
        d = R[:, 0]
        out.append((p + d * L / 2, R @ to_z, L, r))
        p = p + d * L
    # forearm: from the wrist backwards (-x), rising by forearm_pitch
    wrist = np.array([-PALM_HALF[0] + 0.005, 0.0, 0.004])
    d = np.array([-math.cos(pose.forearm_pitch), 0.0, math.sin(pose.forearm_pitch)])
    R = rot_z(math.pi) @ rot_y(-pose.forearm_pitch)   # chain x axis along d
    out.append((wrist + d * (FOREARM_LENGTH / 2 + 0.01), R @ to_z, FOREARM_LENGTH, FOREARM_RADIUS))
    return out


def skin_texture(tone: Sequence[float], rng: np.random.Generator, size: int = 64) -> np.ndarray:
    """An RGB uint8 texture: the tone with low-frequency blotches and fine noise."""
    import cv2

    low = cv2.resize(rng.normal(0.0, 1.0, size=(6, 6)).astype(np.float32), (size, size),
                     interpolation=cv2.INTER_CUBIC)
    fine = rng.normal(0.0, 1.0, size=(size, size)).astype(np.float32)
    shade = 1.0 + 0.06 * low + 0.025 * fine
    rgb = np.clip(np.asarray(tone, dtype=np.float32)[None, None, :] * shade[..., None], 0.0, 1.0)
    redness = 0.03 * np.clip(low, 0, None)[..., None] * np.array([1.0, -0.5, -0.5], dtype=np.float32)
    return (np.clip(rgb + redness, 0.0, 1.0) * 255).astype(np.uint8)


@dataclass
class Hand:
    """A hand placed in a scene."""
    client: object
    body: int
    posture: str
    tone: tuple[float, float, float]
    right: bool
    target_body: int | None = None
    contact_distance: float = math.inf      # m, to the target object (after placement)
    adjacent: list[int] = field(default_factory=list)   # object bodies within 1 cm

    link_names = LINK_NAMES

    def mask(self, frame) -> np.ndarray:
        """Hand-and-forearm mask of a rendered :class:`~qfaap.sim.camera.Frame`."""
        return frame.seg == self.body

    def distance_to(self, body: int, max_distance: float = 0.05) -> float:
        return min_distance(self.client, self.body, body, max_distance)

    def remove(self) -> None:
        self.client.removeBody(self.body)


def create_hand(client, pose: HandPose, tone: Sequence[float], rng: np.random.Generator, *,
                right: bool = True, position=(0.0, 0.0, 0.0), orientation=(0.0, 0.0, 0.0, 1.0),
                texture: bool = True) -> int:
    """Create the hand multibody (static, ghost towards the robot) and return its body id."""
    segs = _segments(pose)
    S = np.diag([1.0, -1.0 if not right else 1.0, 1.0])
    tone = np.clip(np.asarray(tone, dtype=np.float64) * (1.0 + rng.uniform(-0.05, 0.05)), 0.0, 1.0)
    rgba_palm = [*np.clip(tone * 1.03, 0, 1), 1.0]
    # Rounded palm: a box core with capsules along its four edges (5 sub-shapes, well under the
    # 16-shape limit of compound shapes).
    hx, hy, hz = PALM_HALF
    core = [hx - hz * 0.5, hy - hz, hz]
    along_x = quat_from_matrix(rot_y(math.pi / 2))
    along_y = quat_from_matrix(rot_x(math.pi / 2))
    kinds = [client.GEOM_BOX, client.GEOM_CAPSULE, client.GEOM_CAPSULE, client.GEOM_CAPSULE, client.GEOM_CAPSULE]
    radii = [0.0, hz, hz, hz * 0.95, hz]
    lengths = [0.0, 2 * hx - 2 * hz, 2 * hx - 2 * hz, 2 * (hy - hz), 2 * (hy - hz)]
    positions = [[-hz * 0.5, 0, 0], [-hz * 0.5 + 0.0, hy - hz, 0], [-hz * 0.5, -(hy - hz), 0],
                 [hx - hz, 0, 0], [-hx + hz * 0.5, 0, 0]]
    orientations = [[0, 0, 0, 1], along_x, along_x, along_y, along_y]
    half_extents = [core] + [[0, 0, 0]] * 4
    palm_col = client.createCollisionShapeArray(kinds, radii=radii, halfExtents=half_extents, lengths=lengths,
                                                collisionFramePositions=positions,
                                                collisionFrameOrientations=orientations)
    palm_vis = client.createVisualShapeArray(kinds, radii=radii, halfExtents=half_extents, lengths=lengths,
                                             visualFramePositions=positions, visualFrameOrientations=orientations,
                                             rgbaColors=[rgba_palm] * 5)
    cols, viss, poss, orns = [], [], [], []
    for mid, R, L, r in segs:
        if not right:   # mirror: reflect positions, conjugate rotations (capsules are symmetric)
            mid, R = S @ mid, S @ R @ S
            if np.linalg.det(R) < 0:
                R = R @ np.diag([1.0, -1.0, 1.0])
        cols.append(client.createCollisionShape(client.GEOM_CAPSULE, radius=r, height=L))
        jitter = np.clip(tone * (1.0 + rng.uniform(-0.025, 0.025)), 0, 1)
        viss.append(client.createVisualShape(client.GEOM_CAPSULE, radius=r, length=L, rgbaColor=[*jitter, 1.0]))
        poss.append(mid.tolist())
        orns.append(quat_from_matrix(R))
    n = len(segs)
    body = client.createMultiBody(
        baseMass=0, baseCollisionShapeIndex=palm_col, baseVisualShapeIndex=palm_vis,
        basePosition=list(position), baseOrientation=list(orientation),
        linkMasses=[0.0] * n, linkCollisionShapeIndices=cols, linkVisualShapeIndices=viss,
        linkPositions=poss, linkOrientations=orns, linkInertialFramePositions=[[0, 0, 0]] * n,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * n, linkParentIndices=[0] * n,
        linkJointTypes=[client.JOINT_FIXED] * n, linkJointAxis=[[0, 0, 1]] * n)
    if body < 0:
        raise SimError("PyBullet could not create the hand body")
    set_group(client, body, GROUP_HAND, MASK_HAND)
    if texture:
        import cv2

        tex = skin_texture(tone, rng)
        fd, path = tempfile.mkstemp(suffix=".png", prefix="qfaap_skin_")
        os.close(fd)
        try:
            cv2.imwrite(path, tex[..., ::-1])
            tex_id = client.loadTexture(path)
        finally:
            os.unlink(path)
        for link in range(-1, n):
            client.changeVisualShape(body, link, textureUniqueId=tex_id, rgbaColor=[1, 1, 1, 1])
    return body


def place_hand(scene, target, rng: np.random.Generator, *, posture: Posture | None = None,
               gap: float | None = None, max_tries: int = 16) -> Hand:
    """Place a hand that touches or nearly touches (``gap``, 0-1 cm) ``target``.

    ``target`` is a :class:`~qfaap.sim.scene.SceneObject`, its body id or its
    object id. The hand approaches horizontally from a random heading (not
    from the robot's side), its forearm leaving the image; it rests just above
    the table and never penetrates the table or another object. Raises
    :class:`SimError` if no placement is found in ``max_tries`` headings.
    """
    from .scene import TABLE_TOP

    client = scene.client
    target_body = _resolve_target(scene, target)
    others = [b for b in scene.object_bodies() if b != target_body]
    centre = np.asarray(client.getBasePositionAndOrientation(target_body)[0])
    for attempt in range(max_tries):
        name = posture or POSTURES[int(rng.integers(len(POSTURES)))]
        pose = sample_posture(name, rng)
        tone = SKIN_TONES[int(rng.integers(len(SKIN_TONES)))]
        right = bool(rng.random() < 0.8)
        g = float(rng.uniform(0.0005, 0.0095)) if gap is None else float(gap)
        if not 0.0 <= g <= 0.01:
            raise SimError(f"hand gap must be within 0-0.01 m, got {g}")
        # heading = direction from the object to the wrist; the robot sits at -x, so skip +-50 deg of it.
        # Prefer headings that keep the palm in view (an object near the border is approached from inside).
        for _ in range(24 if attempt < max_tries // 2 else 1):
            heading = float(rng.uniform(-math.pi + math.radians(50), math.pi - math.radians(50)))
            palm = centre + 0.11 * np.array([math.cos(heading), math.sin(heading), 0.0])
            if _in_view(palm):
                break
        roll = float(rng.choice([0.0, 0.0, rng.uniform(-0.6, 0.6), math.pi / 2 * (1 if right else -1)]))
        pitch = float(rng.uniform(0.0, 0.25))
        # fingers point back towards the object: hand x = -(cos h, sin h)
        R = rot_z(heading + math.pi) @ rot_y(pitch) @ rot_x(roll)
        orn = quat_from_matrix(R)
        body = create_hand(client, pose, tone, rng, right=right, position=(0, 0, 5), orientation=orn)
        hand = Hand(client, body, name, tuple(tone), right, target_body)
        out = np.array([math.cos(heading), math.sin(heading), 0.0])
        lift = float(rng.uniform(0.001, 0.006))
        if _slide_to_gap(client, hand, target_body, others, scene.table, centre, out, R, orn, g, lift, TABLE_TOP):
            hand.contact_distance = hand.distance_to(target_body)
            hand.adjacent = [b for b in scene.object_bodies() if hand.distance_to(b, 0.011) <= 0.01]
            return hand
        hand.remove()
    raise SimError(f"could not place a hand next to body {target_body} in {max_tries} tries")


def _in_view(point: np.ndarray, margin: float = 8.0) -> bool:
    from .scene import _LAYOUT_CAMERA, observation_camera_pose

    u, v, _ = _LAYOUT_CAMERA.world_to_pixel(point, observation_camera_pose())
    size = _LAYOUT_CAMERA.intrinsics.width
    return margin <= u <= size - 1 - margin and margin <= v <= size - 1 - margin


def _resolve_target(scene, target) -> int:
    if hasattr(target, "body"):
        return int(target.body)
    if isinstance(target, (int, np.integer)):
        scene.object_by_body(int(target))
        return int(target)
    for o in scene.objects:
        if o.object_id == target:
            return o.body
    raise SimError(f"object {target!r} is not in this scene")


def _slide_to_gap(client, hand: Hand, target: int, others: list[int], table: int, centre: np.ndarray,
                  out: np.ndarray, R: np.ndarray, orn, gap: float, lift: float, table_top: float) -> bool:
    """Move the hand along ``out`` (and up, clear of the table) until it is ``gap`` from the target."""

    def put(s: float, z: float) -> None:
        client.resetBasePositionAndOrientation(hand.body, (centre + out * s + np.array([0, 0, z - centre[2]])).tolist(),
                                               orn)

    def lowest(s: float) -> float:
        put(s, 1.0)
        lo = min(client.getAABB(hand.body, link)[0][2] for link in range(-1, client.getNumJoints(hand.body)))
        return lo - 1.0

    # Height: the lowest point of the hand `lift` above the table (AABBs are conservative for capsules).
    z = table_top + lift - lowest(0.3)
    for _ in range(6):
        far, near = 0.45, 0.0
        put(far, z)
        if min_distance(client, hand.body, target, 0.05) <= gap:
            return False
        for _ in range(30):   # bisection on the distance along `out`
            mid = 0.5 * (far + near)
            put(mid, z)
            d = min_distance(client, hand.body, target, 0.05)
            if d > gap:
                far = mid
            else:
                near = mid
            if far - near < 1e-4:
                break
        put(far, z)
        d = min_distance(client, hand.body, target, 0.05)
        d_table = min_distance(client, hand.body, table, 0.01)
        if d_table < 0.0:
            z += -d_table + 0.001    # exact capsule-table penetration: lift and slide again
            continue
        if not (0.0 <= d <= 0.0105 and abs(d - gap) < 1e-3):
            return False
        d_other = min([min_distance(client, hand.body, b, 0.01) for b in others], default=math.inf)
        if d_other < 0.0:
            z += -d_other + 0.001    # over a neighbour: lift and slide again
            continue
        return True
    return False
