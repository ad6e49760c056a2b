"""Scenes: a table, pybullet_data objects, a fixed train / novel split, seeded layouts.

Everything a scene does is reproducible from ``(seed, index)``: each concern
(layout, appearance, hand, trial) draws from its own numpy stream
``default_rng([seed, index, stream])``, so adding a hand or changing the
lighting never moves the objects.

World frame = robot base frame. The table top is 0.28 m above the robot base,
so that the real robot's observation pose (TCP 780 mm above the base) puts the
camera about 0.65 m above the table, as SPEC §7 asks.
"""

from __future__ import annotations

import colorsys
import hashlib
import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Literal, Sequence

import numpy as np

from ._bullet import (GROUP_OBJECT, GROUP_TABLE, MASK_ALL, SimError, connect, homogeneous, pybullet_data_path,
                      set_group, tool_down_matrix)
from .camera import Camera, Frame, Intrinsics, Lighting
from .robot import CAMERA_IN_FLANGE, OBSERVATION_TCP, OBSERVATION_YAW, TCP_OFFSET, Robot

TABLE_TOP = 0.28
TABLE_CENTRE = (0.58, 0.05)
TABLE_HALF = (0.38, 0.50)
TABLE_THICKNESS = 0.04
OBJECT_MASS = 0.1   # kg, every object (random_urdfs' own value)

_LAYOUT_CAMERA = Camera(224)
STREAM_LAYOUT, STREAM_APPEARANCE, STREAM_HAND, STREAM_TRIAL, STREAM_LABELS = 0, 1, 2, 3, 4
STREAM_RANDOMIZE = 5   # make-dataset --randomize (qfaap.sim.randomize); off by default
Layout = Literal["single", "pair", "clutter"]
Split = Literal["train", "novel", "all"]


def rng_for(seed: int, index: int, stream: int) -> np.random.Generator:
    """The numpy generator of one concern of scene ``index`` under ``seed``."""
    return np.random.default_rng([int(seed), int(index), int(stream)])


def observation_camera_pose(tcp: Sequence[float] = OBSERVATION_TCP, yaw: float = OBSERVATION_YAW) -> np.ndarray:
    """World pose of the colour optical frame when the TCP is at ``tcp``, tool down (no robot needed)."""
    R = tool_down_matrix(yaw)
    flange = homogeneous(R, np.asarray(tcp, dtype=np.float64) - R @ np.array([0.0, 0.0, TCP_OFFSET]))
    return flange @ CAMERA_IN_FLANGE


# ---------------------------------------------------------------------------------------------
# Object catalogue and split

@dataclass(frozen=True)
class ObjectSpec:
    id: str
    path: str          # relative to pybullet_data
    kind: Literal["urdf", "mesh"] = "urdf"
    upright: bool = False   # drop with a yaw only (mugs, ducks) instead of a random orientation


_OTHERS = [
    ObjectSpec("duck", "duck_vhacd.urdf", upright=True),
    ObjectSpec("lego", "lego/lego.urdf"),
    ObjectSpec("jenga", "jenga/jenga.urdf"),
    ObjectSpec("mug", "objects/mug.urdf", upright=True),
    ObjectSpec("teddy", "teddy_vhacd.urdf", upright=True),
    ObjectSpec("cube", "cube_small.urdf"),
    ObjectSpec("block", "block.urdf"),
    ObjectSpec("toy_cube", "toys/cube.obj", kind="mesh"),
    ObjectSpec("toy_cylinder", "toys/cylinder.obj", kind="mesh"),
    ObjectSpec("toy_prism", "toys/prism.obj", kind="mesh"),
]


@lru_cache(maxsize=1)
def catalogue() -> dict[str, ObjectSpec]:
    """Every object id: ``rnd000`` ... ``rnd999`` (pybullet_data/random_urdfs) and named others."""
    objs = {f"rnd{i:03d}": ObjectSpec(f"rnd{i:03d}", f"random_urdfs/{i:03d}/{i:03d}.urdf") for i in range(1000)}
    objs.update({o.id: o for o in _OTHERS})
    return objs


def _hash01(text: str) -> float:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big") / 2.0 ** 64


def object_split(split: Split) -> list[str]:
    """The fixed split: an object is novel when sha256(id) falls in the lowest fifth (about 20 %)."""
    ids = sorted(catalogue())
    if split == "all":
        return ids
    novel = [i for i in ids if _hash01("split:" + i) < 0.2]
    if split == "novel":
        return novel
    if split == "train":
        return [i for i in ids if _hash01("split:" + i) >= 0.2]
    raise SimError(f"unknown object split {split!r}: use train, novel or all")


def trial_objects(n: int = 20) -> list[str]:
    """The trial set: the ``n`` novel random_urdfs objects with the smallest hash (SPEC §7: 20 novel objects)."""
    novel = [i for i in object_split("novel") if i.startswith("rnd")]
    return sorted(novel, key=lambda i: _hash01("trial:" + i))[:n]


def check_object_id(object_id: str, split: Split = "all") -> ObjectSpec:
    cat = catalogue()
    if object_id not in cat:
        raise SimError(f"unknown object id {object_id!r}: ids are rnd000..rnd999 or one of "
                       f"{', '.join(o.id for o in _OTHERS)}")
    if split != "all" and object_id not in set(object_split(split)):
        raise SimError(f"object id {object_id!r} is not in the {split} split")
    return cat[object_id]


def object_size(object_id: str) -> float:
    """Target longest side (m) of an object once scaled: fixed per id, 45-80 mm (fits the 84 mm stroke)."""
    return 0.045 + 0.035 * _hash01("size:" + object_id)


# ---------------------------------------------------------------------------------------------
# The scene

@dataclass
class SceneObject:
    body: int          # PyBullet body id = its value in the segmentation buffer
    object_id: str
    scale: float


@dataclass
class SceneInfo:
    seed: int
    index: int
    layout: str
    objects: list[SceneObject] = field(default_factory=list)


class Scene:
    """One PyBullet client with a table, objects, optionally the robot, and the camera.

    Use as a context manager (``with Scene(...) as sc:``) or call :meth:`close`;
    the client is always disconnected. :meth:`build` lays out a new scene in the
    same client (the simulation is reset first), so a worker can reuse it.
    """

    def __init__(self, size: int = 224, with_robot: bool = False):
        self.client = connect()
        self.camera = Camera(Intrinsics.centred(size))
        self.with_robot = with_robot
        self.robot: Robot | None = None
        self.table = -1
        self.info = SceneInfo(0, 0, "empty")
        self.lighting = Lighting()
        self._unit_extent: dict[str, np.ndarray] = {}
        self._reset()

    # -- lifecycle
    def close(self) -> None:
        if self.client is not None:
            try:
                self.client.disconnect()
            finally:
                self.client = None

    def __enter__(self) -> "Scene":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - safety net only
        try:
            self.close()
        except Exception:
            pass

    def _reset(self) -> None:
        c = self.client
        c.resetSimulation()
        c.setGravity(0, 0, -9.81)
        c.setTimeStep(1.0 / 240.0)
        c.setPhysicsEngineParameter(numSolverIterations=50)
        half = [TABLE_HALF[0], TABLE_HALF[1], TABLE_THICKNESS / 2]
        col = c.createCollisionShape(c.GEOM_BOX, halfExtents=half)
        vis = c.createVisualShape(c.GEOM_BOX, halfExtents=half, rgbaColor=[0.55, 0.55, 0.52, 1])
        self.table = c.createMultiBody(0, col, vis, [TABLE_CENTRE[0], TABLE_CENTRE[1], TABLE_TOP - TABLE_THICKNESS / 2])
        c.changeDynamics(self.table, -1, lateralFriction=1.0)
        set_group(c, self.table, GROUP_TABLE, MASK_ALL)
        self.robot = Robot(c) if self.with_robot else None
        if self.robot is not None:
            self.robot.move_to_observation()

    # -- objects
    def _unit_size(self, spec: ObjectSpec) -> np.ndarray:
        """AABB extents of an object at scale 1 (measured once per object and scene client)."""
        if spec.id not in self._unit_extent:
            body = self._load(spec, 1.0, (0, 0, -5), (0, 0, 0, 1))
            lo, hi = _body_aabb(self.client, body)
            self.client.removeBody(body)
            self._unit_extent[spec.id] = np.asarray(hi) - np.asarray(lo)
        return self._unit_extent[spec.id]

    def _load(self, spec: ObjectSpec, scale: float, pos, orn) -> int:
        c = self.client
        path = str(pybullet_data_path() / spec.path)
        if spec.kind == "urdf":
            body = c.loadURDF(path, list(pos), list(orn), globalScaling=float(scale))
        else:
            # these OBJs sit far from their own origin (they come from one shape-sorter scene):
            # centre them so the body's position is the object's
            s = [float(scale)] * 3
            off = (-_obj_centre(path) * scale).tolist()
            col = c.createCollisionShape(c.GEOM_MESH, fileName=path, meshScale=s, collisionFramePosition=off)
            vis = c.createVisualShape(c.GEOM_MESH, fileName=path, meshScale=s, visualFramePosition=off)
            body = c.createMultiBody(OBJECT_MASS, col, vis, list(pos), list(orn))
        if body < 0:
            raise SimError(f"PyBullet could not load object {spec.id} from {path}")
        return body

    def add_object(self, object_id: str, position: Sequence[float], orientation=(0, 0, 0, 1),
                   color: Sequence[float] | None = None) -> SceneObject:
        """Load ``object_id`` scaled to its fixed size at ``position`` (world, m)."""
        spec = check_object_id(object_id)
        scale = object_size(object_id) / float(np.max(self._unit_size(spec)))
        body = self._load(spec, scale, position, orientation)
        c = self.client
        for link in range(-1, c.getNumJoints(body)):
            c.changeDynamics(body, link, mass=OBJECT_MASS if link == -1 else 0.01, lateralFriction=1.0,
                             rollingFriction=0.0005, spinningFriction=0.001)
        set_group(c, body, GROUP_OBJECT, MASK_ALL)
        if color is not None:
            for link in range(-1, c.getNumJoints(body)):
                c.changeVisualShape(body, link, rgbaColor=list(color))
        obj = SceneObject(body, object_id, float(scale))
        self.info.objects.append(obj)
        return obj

    def remove_object(self, obj: SceneObject) -> None:
        self.client.removeBody(obj.body)
        self.info.objects = [o for o in self.info.objects if o.body != obj.body]

    @property
    def objects(self) -> list[SceneObject]:
        return self.info.objects

    def object_by_body(self, body: int) -> SceneObject:
        for o in self.info.objects:
            if o.body == body:
                return o
        raise SimError(f"no object with body id {body} in this scene")

    # -- layouts
    def build(self, layout: Layout, seed: int, index: int, *, split: Split = "train",
              object_ids: Sequence[str] | None = None, n_objects: int | None = None,
              pair_gap: float | None = None) -> SceneInfo:
        """Reset and lay out scene ``index`` of ``seed``: objects dropped and settled by physics.

        ``single``: one object near the image centre; ``pair``: two objects
        6-11 cm apart centre to centre, or, with ``pair_gap`` (m), with that
        free gap between them (:meth:`set_pair_gap`; None keeps the centre
        distance layout, bit for bit); ``clutter``: ``n_objects`` (default 10)
        dropped at least 4 cm apart in a 17 cm square. Objects are drawn from
        ``split`` unless ``object_ids`` names them (each must be in the split).
        """
        if layout not in ("single", "pair", "clutter"):
            raise SimError(f"unknown layout {layout!r}: use single, pair or clutter")
        if pair_gap is not None:
            pair_gap = check_pair_gap(pair_gap)
        n = {"single": 1, "pair": 2, "clutter": 10}[layout] if n_objects is None else int(n_objects)
        if n < 1:
            raise SimError(f"a scene needs at least one object, got {n}")
        rng = rng_for(seed, index, STREAM_LAYOUT)
        app = rng_for(seed, index, STREAM_APPEARANCE)
        if object_ids is None:
            pool = object_split(split)
            object_ids = [pool[i] for i in rng.choice(len(pool), size=n, replace=False)]
        else:
            object_ids = list(object_ids)
            for oid in object_ids:
                check_object_id(oid, split)
        self._reset()
        self.info = SceneInfo(int(seed), int(index), layout)
        self.lighting = Lighting.random(app)
        self._paint_table(app)
        centre = self.view_centre()
        spread = None
        if layout == "pair" and pair_gap is not None:
            # dropped about that far apart (longest sides / 2 + the gap) so they settle apart; placed exactly below
            spread = 0.5 * sum(object_size(o) for o in object_ids[:2]) + pair_gap + 0.01
        positions = _layout_positions(layout, len(object_ids), rng, spread) + centre[:2]
        for k, (oid, xy) in enumerate(zip(object_ids, positions)):
            spec = catalogue()[oid]
            if spec.upright:
                orn = self.client.getQuaternionFromEuler([0, 0, rng.uniform(-math.pi, math.pi)])
            else:
                q = rng.normal(size=4)
                orn = tuple(q / np.linalg.norm(q))
            z = TABLE_TOP + 0.05 + (0.01 * k if layout == "clutter" else 0.0)
            self.add_object(oid, (xy[0], xy[1], z), orn, color=_object_color(app))
        self.settle()
        # Objects that rolled out of view are dropped again near the centre (twice at most),
        # then left out of the scene.
        for attempt in range(3):
            lost = [o for o in self.objects if not self._in_view(o)]
            if not lost:
                break
            for k, obj in enumerate(lost):
                self.remove_object(obj)
                if attempt < 2:
                    xy = centre[:2] + rng.uniform(-0.04, 0.04, size=2)
                    self.add_object(obj.object_id, (xy[0], xy[1], TABLE_TOP + 0.08 + 0.045 * k),
                                    orn, color=_object_color(app))
            if attempt < 2:
                self.settle()
        if not self.objects:
            raise SimError(f"scene {index} of seed {seed} lost all its objects while settling")
        if layout == "pair" and pair_gap is not None and len(self.objects) == 2:
            self.set_pair_gap(pair_gap, positions[:2].mean(axis=0))
            if not all(self._in_view(o) for o in self.objects):   # a wide pair off the centre: centre it
                self.set_pair_gap(pair_gap, centre[:2])
            if not all(self._in_view(o) for o in self.objects):
                raise SimError(f"scene {index} of seed {seed}: a pair {pair_gap:g} m apart does not fit the view")
        return self.info

    def object_gap(self, a: int, b: int, max_distance: float = 1.0) -> float:
        """The free gap (m) between object bodies ``a`` and ``b``: the shortest distance between their collision
        shapes (negative when they overlap; ``max_distance`` when farther)."""
        pts = self.client.getClosestPoints(a, b, max_distance)
        return float(min(pt[8] for pt in pts)) if pts else float(max_distance)

    def set_pair_gap(self, gap: float, midpoint: Sequence[float] | None = None, tol: float = 0.002,
                     rounds: int = 3) -> float:
        """Slide the two resting objects of a pair apart (or together) along the line between them until the
        free gap between them (:meth:`object_gap`) is ``gap`` (m), then let them settle; returns the gap
        reached.

        Each keeps its orientation; the pair's midpoint goes to ``midpoint``
        (xy, default where it is). The gap is found by bisection on the
        separation, then physics settles the pair (120 steps at least); that
        is repeated (``rounds`` at most) while the settled gap is more than
        ``tol`` off, so the gap holds to a few millimetres.
        """
        gap = check_pair_gap(gap)
        if len(self.objects) != 2:
            raise SimError(f"a pair gap needs two objects in the scene, it has {len(self.objects)}")
        c = self.client
        a, b = (o.body for o in self.objects)
        reached = self.object_gap(a, b)
        for _ in range(rounds):
            (pa, qa), (pb, qb) = (c.getBasePositionAndOrientation(x) for x in (a, b))
            pa, pb = np.asarray(pa), np.asarray(pb)
            d = (pb - pa)[:2]
            norm = float(np.linalg.norm(d))
            u = np.array([d[0] / norm, d[1] / norm, 0.0]) if norm > 1e-6 else np.array([1.0, 0.0, 0.0])
            mid = np.array([*(np.asarray(midpoint, dtype=np.float64)[:2] if midpoint is not None
                              else 0.5 * (pa + pb)[:2]), 0.0])

            def place(s: float, mid=mid, u=u, pa=pa, qa=qa, pb=pb, qb=qb) -> float:
                c.resetBasePositionAndOrientation(a, [mid[0] - 0.5 * s * u[0], mid[1] - 0.5 * s * u[1], pa[2]], qa)
                c.resetBasePositionAndOrientation(b, [mid[0] + 0.5 * s * u[0], mid[1] + 0.5 * s * u[1], pb[2]], qb)
                return self.object_gap(a, b)

            lo, hi = 0.0, norm + gap + 0.05
            while place(hi) < gap and hi < 1.0:
                lo, hi = hi, 2.0 * hi
            for _ in range(40):
                mid_s = 0.5 * (lo + hi)
                if place(mid_s) < gap:
                    lo = mid_s
                else:
                    hi = mid_s
                if hi - lo < 1e-4:
                    break
            place(hi)
            for x in (a, b):
                c.resetBaseVelocity(x, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
            self.settle()
            reached = self.object_gap(a, b)
            if abs(reached - gap) <= tol:
                break
        return reached

    def settle(self, max_steps: int = 1200, min_steps: int = 120, check_every: int = 30, tol: float = 2e-3) -> int:
        """Step physics until every object is at rest twice in a row (or ``max_steps``); return the steps."""
        c = self.client
        steps, calm = 0, 0
        while steps < max_steps:
            for _ in range(check_every):
                c.stepSimulation()
            steps += check_every
            still = all(np.linalg.norm(c.getBaseVelocity(o.body)[0]) < tol and
                        np.linalg.norm(c.getBaseVelocity(o.body)[1]) < 20 * tol for o in self.objects)
            calm = calm + 1 if still else 0
            if calm >= 2 and steps >= min_steps:
                break
        return steps

    def _paint_table(self, rng: np.random.Generator) -> None:
        h, s, v = rng.uniform(0, 1), rng.uniform(0.0, 0.35), rng.uniform(0.35, 0.85)
        if h < 0.14 or h > 0.85:   # reddish-brown tables look like skin: keep them nearly grey
            s = min(s, 0.08)
        self.client.changeVisualShape(self.table, -1, rgbaColor=[*colorsys.hsv_to_rgb(h, s, v), 1.0])

    def _in_view(self, obj: SceneObject, margin: float = 4.0) -> bool:
        pos = self.client.getBasePositionAndOrientation(obj.body)[0]
        if pos[2] < TABLE_TOP - 0.01:
            return False
        # layouts are made for the 224 px view whatever the render size, so scenes do not depend on it
        u, v, _ = _LAYOUT_CAMERA.world_to_pixel(np.array(pos), observation_camera_pose())
        intr = _LAYOUT_CAMERA.intrinsics
        return margin <= u <= intr.width - 1 - margin and margin <= v <= intr.height - 1 - margin

    # -- camera
    def camera_pose(self) -> np.ndarray:
        """The eye-in-hand camera: from the robot when it is loaded, else at the observation pose."""
        if self.robot is not None:
            return self.robot.camera_pose()
        return observation_camera_pose()

    def view_centre(self) -> np.ndarray:
        """Where the optical axis of the observation camera meets the table top (world, m)."""
        T = observation_camera_pose()
        o, d = T[:3, 3], T[:3, 2]
        t = (TABLE_TOP - o[2]) / d[2]
        return o + t * d

    def render(self, T_world_cam: np.ndarray | None = None) -> Frame:
        return self.camera.render(self.client, self.camera_pose() if T_world_cam is None else T_world_cam,
                                  self.lighting)

    def object_bodies(self) -> list[int]:
        return [o.body for o in self.objects]


#: the largest pair gap (m): farther apart, the pair no longer fits the camera's view of the table
MAX_PAIR_GAP = 0.12


def check_pair_gap(gap) -> float:
    """A pair gap (m) within 0 - :data:`MAX_PAIR_GAP`; anything else is a one-line :class:`SimError`."""
    try:
        g = float(gap)
    except (TypeError, ValueError):
        raise SimError(f"pair gap must be a number of metres, got {gap!r}") from None
    if not 0.0 <= g <= MAX_PAIR_GAP:
        raise SimError(f"pair gap must be within 0-{MAX_PAIR_GAP:g} m (the pair must fit the view), got {g:g}")
    return g


def _layout_positions(layout: str, n: int, rng: np.random.Generator, pair_spread: float | None = None
                      ) -> np.ndarray:
    if layout == "single":
        return rng.uniform(-0.03, 0.03, size=(1, 2))
    if layout == "pair":
        d = rng.uniform(0.06, 0.11)
        if pair_spread is not None:   # drawn all the same, so the rest of the stream is today's
            d = float(pair_spread)
        a = rng.uniform(-math.pi, math.pi)
        c = rng.uniform(-0.02, 0.02, size=2)
        off = 0.5 * d * np.array([math.cos(a), math.sin(a)])
        return np.stack([c - off, c + off])[:n]
    # clutter: dart throwing in a 17 cm square with a 4 cm minimum spacing, so most objects touch
    # or nearly touch a neighbour without being buried under a pile
    pts: list[np.ndarray] = []
    for _ in range(4000):
        if len(pts) == n:
            break
        p = rng.uniform(-0.085, 0.085, size=2)
        if all(np.linalg.norm(p - q) >= 0.04 for q in pts):
            pts.append(p)
    while len(pts) < n:
        pts.append(rng.uniform(-0.085, 0.085, size=2))
    return np.stack(pts)


def _object_color(rng: np.random.Generator) -> list[float]:
    h, s, v = rng.uniform(0, 1), rng.uniform(0.35, 0.95), rng.uniform(0.35, 0.95)
    return [*colorsys.hsv_to_rgb(h, s, v), 1.0]


@lru_cache(maxsize=None)
def _obj_centre(path: str) -> np.ndarray:
    """Centre of the bounding box of an OBJ file's vertices."""
    pts = []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                pts.append([float(v) for v in line.split()[1:4]])
    if not pts:
        raise SimError(f"mesh without vertices: {path}")
    arr = np.asarray(pts)
    return (arr.min(axis=0) + arr.max(axis=0)) / 2


def _body_aabb(client, body: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = (np.array(v) for v in client.getAABB(body, -1))
    for link in range(client.getNumJoints(body)):
        a, b = client.getAABB(body, link)
        lo, hi = np.minimum(lo, a), np.maximum(hi, b)
    return lo, hi
