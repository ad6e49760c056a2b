"""The eye-in-hand D435 colour camera: rendering, pixel <-> world (paper Eq. 15-17).

The camera is rendered directly at the model's input size S with the D435's
focal length (fx = fy = 612 px) and a centred principal point, which is the
same image as QFAAP's S x S centre crop of the 640 x 480 stream (sim.md §4.1).
Pixel coordinates are (u, v) = (column, row) with pixel centres at integers, so
the principal point of an S-wide image is (S - 1) / 2.

Frames: the optical frame has z forward (viewing direction), x to the image
right and y to the image bottom; ``T_world_cam`` (4x4) maps optical-frame
points into the world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

D435_FOCAL = 612.0


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def centred(cls, width: int, height: int | None = None, fx: float = D435_FOCAL,
                fy: float | None = None) -> "Intrinsics":
        height = width if height is None else height
        return cls(int(width), int(height), float(fx), float(fx if fy is None else fy),
                   (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass
class Frame:
    """One rendered view: RGB uint8 (H,W,3), z-depth float32 metres (H,W), body and link id per pixel."""
    rgb: np.ndarray
    depth: np.ndarray
    seg: np.ndarray        # int32 body unique id per pixel, -1 = background
    seg_link: np.ndarray   # int32 link index per pixel (-1 = base or background)
    T_world_cam: np.ndarray
    intrinsics: Intrinsics

    def mask_of(self, bodies: int | Sequence[int]) -> np.ndarray:
        ids = [bodies] if isinstance(bodies, (int, np.integer)) else list(bodies)
        return np.isin(self.seg, ids)


def projection_matrix(intr: Intrinsics, near: float, far: float) -> list[float]:
    """OpenGL projection (column-major, as PyBullet wants) for pinhole intrinsics and index-centred pixels."""
    W, H = intr.width, intr.height
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * intr.fx / W
    P[0, 2] = 1.0 - 2.0 * (intr.cx + 0.5) / W
    P[1, 1] = 2.0 * intr.fy / H
    P[1, 2] = 2.0 * (intr.cy + 0.5) / H - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return P.T.reshape(-1).tolist()


def view_matrix(T_world_cam: np.ndarray) -> list[float]:
    """OpenGL view matrix (column-major) of an optical frame (OpenGL looks down -z with y up)."""
    T_gl = np.asarray(T_world_cam, dtype=np.float64) @ np.diag([1.0, -1.0, -1.0, 1.0])
    V = np.linalg.inv(T_gl)
    return V.T.reshape(-1).tolist()


@dataclass(frozen=True)
class Lighting:
    direction: tuple[float, float, float] = (0.3, 0.2, 1.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.55
    diffuse: float = 0.5
    specular: float = 0.05

    @classmethod
    def random(cls, rng: np.random.Generator) -> "Lighting":
        d = rng.normal(size=3)
        d[2] = abs(d[2]) + 1.0
        tint = 1.0 - 0.12 * rng.random(3)
        return cls(tuple(float(v) for v in d), tuple(float(v) for v in tint), float(rng.uniform(0.4, 0.7)),
                   float(rng.uniform(0.3, 0.6)), float(rng.uniform(0.0, 0.15)))


class Camera:
    """A pinhole camera that renders with TinyRenderer and converts pixels to world points."""

    def __init__(self, intrinsics: Intrinsics | int = 224, near: float = 0.05, far: float = 2.0):
        self.intrinsics = Intrinsics.centred(intrinsics) if isinstance(intrinsics, int) else intrinsics
        self.near, self.far = float(near), float(far)
        self._proj = projection_matrix(self.intrinsics, self.near, self.far)

    def render(self, client, T_world_cam: np.ndarray, lighting: Lighting | None = None) -> Frame:
        lighting = lighting or Lighting()
        intr = self.intrinsics
        _, _, rgba, depth_buf, seg = client.getCameraImage(
            intr.width, intr.height, viewMatrix=view_matrix(T_world_cam), projectionMatrix=self._proj,
            renderer=client.ER_TINY_RENDERER, shadow=0,
            flags=client.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
            lightDirection=list(lighting.direction), lightColor=list(lighting.color),
            lightAmbientCoeff=lighting.ambient, lightDiffuseCoeff=lighting.diffuse,
            lightSpecularCoeff=lighting.specular)
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(intr.height, intr.width, 4)
        d = np.asarray(depth_buf, dtype=np.float64).reshape(intr.height, intr.width)
        z = (self.far * self.near / (self.far - (self.far - self.near) * d)).astype(np.float32)
        seg = np.asarray(seg, dtype=np.int64).reshape(intr.height, intr.width)
        bg = seg < 0
        body = np.where(bg, -1, seg & 0xFFFFFF).astype(np.int32)
        link = np.where(bg, -1, (seg >> 24) - 1).astype(np.int32)
        return Frame(np.ascontiguousarray(rgba[..., :3]), z, body, link, np.asarray(T_world_cam, dtype=np.float64),
                     intr)

    # -- Eq. 15: pixel + depth -> camera frame
    def deproject(self, u, v, z) -> np.ndarray:
        """Optical-frame points (..., 3) of pixels (u = column, v = row) at z-depth ``z`` (Eq. 15)."""
        u, v, z = np.broadcast_arrays(np.asarray(u, np.float64), np.asarray(v, np.float64), np.asarray(z, np.float64))
        intr = self.intrinsics
        x = (u - intr.cx) / intr.fx * z
        y = (v - intr.cy) / intr.fy * z
        return np.stack([x, y, z], axis=-1)

    # -- Eq. 16: camera frame -> world (the hand-eye transform composed with the robot pose)
    def pixel_to_world(self, u, v, z, T_world_cam: np.ndarray) -> np.ndarray:
        p = self.deproject(u, v, z)
        T = np.asarray(T_world_cam, dtype=np.float64)
        return p @ T[:3, :3].T + T[:3, 3]

    def world_to_pixel(self, points, T_world_cam: np.ndarray) -> np.ndarray:
        """(u, v, z) per world point (..., 3): the inverse of :meth:`pixel_to_world`."""
        P = np.asarray(points, dtype=np.float64)
        T = np.linalg.inv(np.asarray(T_world_cam, dtype=np.float64))
        c = P @ T[:3, :3].T + T[:3, 3]
        intr = self.intrinsics
        u = intr.fx * c[..., 0] / c[..., 2] + intr.cx
        v = intr.fy * c[..., 1] / c[..., 2] + intr.cy
        return np.stack([u, v, c[..., 2]], axis=-1)

    # -- Eq. 17: grasp width / angle in pixels -> gripper stroke / yaw
    def grasp_to_world(self, x: float, y: float, angle: float, opening_px: float, z: float,
                       T_world_cam: np.ndarray) -> tuple[np.ndarray, float, float]:
        """World position, gripper yaw and stroke (m) of an image grasp at z-depth ``z``.

        ``angle`` is counter-clockwise on screen, so the closing direction in
        (u, v) is (cos a, -sin a). The xArm gripper closes along its own y axis;
        with the tool down, R = Rz(yaw) Rx(pi) puts that axis along
        (-sin yaw, cos yaw, 0) in the world, so yaw = atan2(d_y, d_x) + pi/2
        for the world closing direction d. Yaw is folded into [-pi/2, pi/2)
        (the gripper is symmetric).
        """
        T = np.asarray(T_world_cam, dtype=np.float64)
        pos = self.pixel_to_world(x, y, z, T)
        d_cam = np.array([math.cos(angle), -math.sin(angle), 0.0])
        d = T[:3, :3] @ d_cam
        yaw = math.atan2(d[1], d[0]) - math.pi / 2
        yaw = (yaw + math.pi / 2) % math.pi - math.pi / 2
        stroke = float(opening_px) * float(z) / self.intrinsics.fx
        return pos, yaw, stroke
