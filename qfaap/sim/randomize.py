"""Domain randomisation of ``make-dataset`` scenes, towards the look of real Cornell images.

One dataclass, :class:`Randomization`, holds every knob: a range ``(lo, hi)``
is drawn uniformly per scene, a ``*_prob`` is the share of scenes where that
effect is on. Its defaults are the ``cornell`` preset (one object on a light
table under warm room light, seen by a Kinect-like sensor); the same values
ship as ``configs/sim/randomize-cornell.yaml``.

What a scene gets is drawn by :func:`draw_look` from its own stream
``(seed, index, STREAM_RANDOMIZE)``, so scene ``i`` looks the same on every
run and resume, and the objects' layout and the hand are those of the plain
scene (their streams are untouched; only which unreachable objects get pruned
can differ, as labels see the jittered camera). Every knob takes a fixed
number of draws whatever its value, so changing one range leaves the other
draws where they were.

Three stages use the drawn :class:`SceneLook`:

1. before rendering (:func:`apply_to_scene`): the table colour, the light
   (direction, colour, intensity; PyBullet's ``getCameraImage`` light
   arguments) and the camera: a tilt about the point the view is centred on,
   a height change along the optical axis and a focal-length change. Labels
   are computed on the frame that camera renders, so they stay right;
2. after rendering (:func:`finish_frame`): textures on the table and object
   pixels and a soft shadow, both placed through the frame's own depth and
   camera, so they lie on the surfaces;
3. sensor effects: colour jitter, blur and noise on RGB; noise, holes along
   depth edges and random hole blobs (0 or NaN, as the loaders expect) on
   depth. Labels never see them.

TinyRenderer's own shadows (``shadow=1``) were tried and left out: with the
light above the table they appear only for some ``lightDistance`` values and
draw stray shadow edges across the table, so shadows are cast here instead.
"""

from __future__ import annotations

import colorsys
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

import numpy as np

from ..errors import ConfigError
from . import imaging
from .camera import D435_FOCAL, Camera, Frame, Intrinsics, Lighting
from .scene import STREAM_RANDOMIZE, TABLE_TOP

Range = tuple[float, float]

#: ``--randomize`` choices
PRESETS = ("none", "cornell")
#: image size the pixel-valued knobs (``*_px``) are given for; they scale with ``--size``
REFERENCE_SIZE = 224


@dataclass(frozen=True)
class Randomization:
    """Every domain-randomisation knob; the defaults are the ``cornell`` preset (see docs/simulator.md)."""
    # table: a plain light board (Cornell's white foam board) or a coloured, textured one
    table_plain_prob: float = 0.6
    table_plain_hue: Range = (0.02, 0.12)        # HSV, 0-1: warm whites
    table_plain_saturation: Range = (0.0, 0.08)
    table_plain_value: Range = (0.86, 0.98)
    table_hue: Range = (0.0, 1.0)
    table_saturation: Range = (0.0, 0.35)
    table_value: Range = (0.35, 0.95)
    table_textures: tuple[str, ...] = imaging.TEXTURES
    table_texture_strength: Range = (0.02, 0.15)  # largest relative change of brightness
    table_texture_scale_m: Range = (0.003, 0.03)  # feature size on the table
    # objects: some get a household colour (Cornell's are often dark and dull), most a texture
    object_recolor_prob: float = 0.6
    object_hue: Range = (0.0, 1.0)
    object_saturation: Range = (0.0, 0.6)
    object_value: Range = (0.08, 0.7)
    object_texture_prob: float = 0.7
    object_textures: tuple[str, ...] = imaging.TEXTURES
    object_texture_strength: Range = (0.05, 0.3)
    object_texture_scale_m: Range = (0.003, 0.02)
    # light
    light_elevation_deg: Range = (40.0, 90.0)    # 90 = straight above the table
    light_tint: Range = (0.0, 0.12)              # each channel of the light colour is 1 minus a draw
    light_intensity: Range = (0.9, 1.2)          # scales the ambient and diffuse coefficients
    light_ambient: Range = (0.35, 0.6)
    light_diffuse: Range = (0.3, 0.5)
    light_specular: Range = (0.0, 0.15)
    shadow_prob: float = 0.6
    shadow_strength: Range = (0.05, 0.25)        # share of light a shadowed table pixel loses
    shadow_blur_px: Range = (2.0, 6.0)
    # camera, about the simulator's top-down observation view
    camera_height_m: Range = (-0.12, 0.02)       # along the optical axis; negative = closer to the table
    camera_tilt_deg: Range = (0.0, 8.0)          # about the view centre on the table, in a random direction
    focal_scale: Range = (0.9, 1.1)              # fx = fy = 612 px times this (field-of-view jitter)
    # RGB sensor
    brightness: Range = (0.9, 1.1)
    contrast: Range = (0.9, 1.1)
    saturation: Range = (0.85, 1.15)
    hue_deg: Range = (-4.0, 4.0)
    blur_px: Range = (0.2, 1.0)
    rgb_noise: Range = (1.0, 4.0)                # Gaussian sigma, 8-bit levels
    # depth sensor (structured light)
    depth_noise_m: Range = (0.0005, 0.002)
    depth_edge_threshold_m: float = 0.01         # a jump this large between neighbours is an edge
    depth_edge_px: Range = (1.0, 3.0)            # width of the sensor shadow beside a nearer surface
    depth_edge_dropout: Range = (0.3, 0.9)       # share of that shadow that drops out
    depth_hole_share: Range = (0.0, 0.02)        # share of the image in random hole blobs
    depth_hole_px: Range = (3.0, 10.0)           # blob size
    depth_hole_value: Literal["zero", "nan"] = "zero"

    def __post_init__(self) -> None:
        # YAML gives lists; keep tuples so the knobs stay hashable and compare equal
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list):
                object.__setattr__(self, f.name, tuple(v))

    def validate(self, source: str = "randomization") -> None:
        """Raise :class:`~qfaap.errors.ConfigError` naming ``source`` and the key of any bad value."""
        for f in dataclasses.fields(self):
            _check_knob(f.name, getattr(self, f.name), source)

    def to_dict(self) -> dict:
        """The knobs as JSON/YAML-ready values (lists for ranges), as the dataset manifest records them."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


#: allowed (low, high) of each range's ends and of each single number
_BOUNDS: dict[str, tuple[float, float]] = {
    "table_plain_prob": (0, 1), "object_texture_prob": (0, 1), "shadow_prob": (0, 1), "object_recolor_prob": (0, 1),
    "object_hue": (0, 1), "object_saturation": (0, 1), "object_value": (0, 1),
    "table_plain_hue": (0, 1), "table_plain_saturation": (0, 1), "table_plain_value": (0, 1),
    "table_hue": (0, 1), "table_saturation": (0, 1), "table_value": (0, 1),
    "table_texture_strength": (0, 1), "object_texture_strength": (0, 1),
    "table_texture_scale_m": (0.0005, 1), "object_texture_scale_m": (0.0005, 1),
    "light_elevation_deg": (5, 90), "light_tint": (0, 1), "light_intensity": (0, 3),
    "light_ambient": (0, 2), "light_diffuse": (0, 2), "light_specular": (0, 2),
    "shadow_strength": (0, 1), "shadow_blur_px": (0, 50),
    "camera_height_m": (-0.3, 0.3), "camera_tilt_deg": (0, 30), "focal_scale": (0.5, 2),
    "brightness": (0, 3), "contrast": (0, 3), "saturation": (0, 3), "hue_deg": (-180, 180),
    "blur_px": (0, 20), "rgb_noise": (0, 100),
    "depth_noise_m": (0, 0.1), "depth_edge_threshold_m": (0.0001, 1), "depth_edge_px": (0, 50),
    "depth_edge_dropout": (0, 1), "depth_hole_share": (0, 0.5), "depth_hole_px": (0.5, 200),
}


def _check_knob(name: str, value, source: str) -> None:
    if name in ("table_textures", "object_textures"):
        bad = [k for k in value if k not in imaging.TEXTURES]
        if bad or not value:
            raise ConfigError(f"{source}: {name} must list textures from {', '.join(imaging.TEXTURES)}; "
                              f"got {list(value)}")
        return
    if name == "depth_hole_value":
        if value not in ("zero", "nan"):
            raise ConfigError(f"{source}: depth_hole_value must be zero or nan, got {value!r}")
        return
    lo, hi = _BOUNDS[name]
    vals = list(value) if isinstance(value, tuple) else [value]
    if isinstance(value, tuple) and len(vals) != 2:
        raise ConfigError(f"{source}: {name} must be a range [low, high], got {list(value)}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in vals):
        raise ConfigError(f"{source}: {name} must hold numbers, got {value!r}")
    if any(not lo <= v <= hi for v in vals):
        raise ConfigError(f"{source}: {name} = {value!r} is outside {lo:g}-{hi:g}")
    if len(vals) == 2 and vals[0] > vals[1]:
        raise ConfigError(f"{source}: {name} = {list(value)} has its low end above its high end")


def load_randomization(path: str | Path) -> Randomization:
    """The ``cornell`` preset with the values of a YAML file on top; unknown keys name themselves and the file."""
    from ..config import load_config

    rz = load_config(Randomization, path)
    rz.validate(str(path))
    return rz


def resolve_randomization(preset: str | None, config: str | Path | None = None) -> Randomization | None:
    """What ``--randomize PRESET`` and ``--randomize-config FILE`` ask for (None = off, the default)."""
    if preset is not None and preset not in PRESETS:
        raise ConfigError(f"unknown --randomize {preset!r}: use {' or '.join(PRESETS)}")
    if config is not None:
        if preset == "none":
            raise ConfigError("--randomize-config changes the cornell preset: drop --randomize none")
        return load_randomization(config)
    return Randomization() if preset == "cornell" else None


# --------------------------------------------------------------------------------------------- drawing

@dataclass(frozen=True)
class SceneLook:
    """What one scene drew: concrete values for every knob (no randomness left except per-pixel noise)."""
    knobs: Randomization
    seed: int
    index: int
    table_rgb: tuple[float, float, float]
    table_texture: str | None
    table_strength: float
    table_cell: float
    lighting: Lighting
    shadow_strength: float       # 0 = no shadow
    shadow_blur_px: float
    tilt_azimuth: float          # rad, world direction the camera tilts towards
    tilt: float                  # rad
    height: float                # m
    focal_scale: float
    brightness: float
    contrast: float
    saturation: float
    hue_deg: float
    blur_px: float
    rgb_noise: float
    depth_noise_m: float
    edge_px: float
    edge_dropout: float
    hole_share: float
    hole_px: float

    def pixel_scale(self, size: int) -> float:
        return float(size) / REFERENCE_SIZE

    def camera(self, size: int) -> Camera:
        """The scene's camera: the D435 intrinsics at ``size`` with the drawn focal length."""
        return Camera(Intrinsics.centred(int(size), fx=D435_FOCAL * self.focal_scale))

    def camera_pose(self, base: np.ndarray, table_top: float) -> np.ndarray:
        """``base`` (optical frame in the world) tilted about where its axis meets the table, then raised."""
        from ._bullet import homogeneous

        base = np.asarray(base, dtype=np.float64)
        o, d = base[:3, 3], base[:3, 2]
        centre = o + (table_top - o[2]) / d[2] * d
        axis = np.array([-math.sin(self.tilt_azimuth), math.cos(self.tilt_azimuth), 0.0])
        R = _axis_angle(axis, self.tilt)
        T = homogeneous(R @ base[:3, :3], centre + R @ (o - centre))
        T[:3, 3] -= self.height * T[:3, 2]     # the optical axis points down: back along it is up
        return T


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation about a unit ``axis``."""
    k = np.asarray(axis, dtype=np.float64)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)


class _Draws:
    """Uniform draws that each take exactly one number from the generator, whatever the range."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def u(self, r: Sequence[float]) -> float:
        lo, hi = float(r[0]), float(r[1])
        return lo + (hi - lo) * float(self.rng.random())

    def chance(self, p: float) -> bool:
        return float(self.rng.random()) < float(p)

    def pick(self, options: Sequence[str]) -> str:
        return options[min(int(float(self.rng.random()) * len(options)), len(options) - 1)]


def stream_rng(seed: int, index: int, *sub: int) -> np.random.Generator:
    """The generator of scene ``index``'s randomisation, or of one of its sub-streams (per-pixel noise, objects)."""
    return np.random.default_rng([int(seed), int(index), STREAM_RANDOMIZE, *map(int, sub)])


def _table_colour(rz: Randomization, dr: _Draws) -> tuple[tuple[float, float, float], bool]:
    plain = dr.chance(rz.table_plain_prob)
    hsv_plain = (dr.u(rz.table_plain_hue), dr.u(rz.table_plain_saturation), dr.u(rz.table_plain_value))
    h, s, v = dr.u(rz.table_hue), dr.u(rz.table_saturation), dr.u(rz.table_value)
    if h < 0.14 or h > 0.85:   # as the scene's own tables: reddish-brown looks like skin, keep it nearly grey
        s = min(s, 0.08)
    rgb = colorsys.hsv_to_rgb(*(hsv_plain if plain else (h, s, v)))
    return (float(rgb[0]), float(rgb[1]), float(rgb[2])), plain


def _lighting(rz: Randomization, dr: _Draws) -> Lighting:
    elev = math.radians(dr.u(rz.light_elevation_deg))
    azim = dr.u((-math.pi, math.pi))
    direction = (math.cos(elev) * math.cos(azim), math.cos(elev) * math.sin(azim), math.sin(elev))
    colour = tuple(1.0 - dr.u(rz.light_tint) for _ in range(3))
    gain = dr.u(rz.light_intensity)
    return Lighting(direction, colour, gain * dr.u(rz.light_ambient), gain * dr.u(rz.light_diffuse),
                    dr.u(rz.light_specular))


def draw_look(rz: Randomization, seed: int, index: int) -> SceneLook:
    """The look of scene ``index`` under ``seed``: a pure function of the three."""
    dr = _Draws(stream_rng(seed, index))
    table_rgb, plain = _table_colour(rz, dr)
    table_texture = dr.pick(rz.table_textures)
    table_strength, table_cell = dr.u(rz.table_texture_strength), dr.u(rz.table_texture_scale_m)
    lighting = _lighting(rz, dr)
    shadow = dr.chance(rz.shadow_prob)
    shadow_strength, shadow_blur = dr.u(rz.shadow_strength), dr.u(rz.shadow_blur_px)
    tilt_azimuth = dr.u((-math.pi, math.pi))
    tilt, height, focal = math.radians(dr.u(rz.camera_tilt_deg)), dr.u(rz.camera_height_m), dr.u(rz.focal_scale)
    return SceneLook(
        rz, int(seed), int(index), table_rgb, None if plain else table_texture, table_strength, table_cell,
        lighting, shadow_strength if shadow else 0.0, shadow_blur, tilt_azimuth, tilt, height, focal,
        brightness=dr.u(rz.brightness), contrast=dr.u(rz.contrast), saturation=dr.u(rz.saturation),
        hue_deg=dr.u(rz.hue_deg), blur_px=dr.u(rz.blur_px), rgb_noise=dr.u(rz.rgb_noise),
        depth_noise_m=dr.u(rz.depth_noise_m), edge_px=dr.u(rz.depth_edge_px),
        edge_dropout=dr.u(rz.depth_edge_dropout), hole_share=dr.u(rz.depth_hole_share),
        hole_px=dr.u(rz.depth_hole_px))


def object_texture(look: SceneLook, body: int) -> tuple[str | None, float, float, np.random.Generator]:
    """(texture or None, strength, cell, generator) of the object with PyBullet id ``body``.

    Each object has its own stream, keyed by its body id (fixed by the
    scene's build order), so removing an object never changes another's look.
    """
    rng = stream_rng(look.seed, look.index, 100, int(body))
    dr = _Draws(rng)
    on = dr.chance(look.knobs.object_texture_prob)
    kind = dr.pick(look.knobs.object_textures)
    strength, cell = dr.u(look.knobs.object_texture_strength), dr.u(look.knobs.object_texture_scale_m)
    return (kind if on else None), strength, cell, rng


def object_colour(look: SceneLook, body: int) -> tuple[float, float, float] | None:
    """The new RGB colour (0-1) of the object with PyBullet id ``body``, or None to keep its own."""
    dr = _Draws(stream_rng(look.seed, look.index, 200, int(body)))
    on = dr.chance(look.knobs.object_recolor_prob)
    rgb = colorsys.hsv_to_rgb(dr.u(look.knobs.object_hue), dr.u(look.knobs.object_saturation),
                              dr.u(look.knobs.object_value))
    return (float(rgb[0]), float(rgb[1]), float(rgb[2])) if on else None


# --------------------------------------------------------------------------------------------- applying

def apply_to_scene(sc, look: SceneLook) -> tuple[Camera, np.ndarray]:
    """Paint the table and the objects and set the light of a built scene; return its camera and pose."""
    c = sc.client
    c.changeVisualShape(sc.table, -1, rgbaColor=[*look.table_rgb, 1.0])
    for body in sc.object_bodies():
        colour = object_colour(look, body)
        if colour is not None:
            for link in range(-1, c.getNumJoints(body)):
                c.changeVisualShape(body, link, rgbaColor=[*colour, 1.0])
    sc.lighting = look.lighting
    camera = look.camera(sc.camera.intrinsics.width)
    return camera, look.camera_pose(sc.camera_pose(), TABLE_TOP)


def _world_points(frame: Frame, mask: np.ndarray) -> np.ndarray:
    """World points (N, 3) of the pixels of ``mask``, in row-major order, through the frame's own camera."""
    rows, cols = np.nonzero(mask)
    return Camera(frame.intrinsics).pixel_to_world(cols, rows, frame.depth[rows, cols], frame.T_world_cam)


def textured(frame: Frame, look: SceneLook, table: int, objects: Sequence[int]) -> np.ndarray:
    """The frame's RGB (float) with the table's and each object's texture (``objects``: body ids)."""
    rgb = frame.rgb.astype(np.float32)
    if look.table_texture is not None:
        m = frame.seg == table
        if m.any():
            xy = _world_points(frame, m)[:, :2]
            pattern = imaging.texture(look.table_texture, xy, look.table_cell, stream_rng(look.seed, look.index, 1))
            rgb = imaging.modulate(rgb, m, pattern, look.table_strength)
    for body in objects:
        kind, strength, cell, rng = object_texture(look, body)
        m = frame.seg == body
        if kind is None or not m.any():
            continue
        rgb = imaging.modulate(rgb, m, imaging.texture(kind, _world_points(frame, m), cell, rng), strength)
    return rgb


def shadowed(rgb: np.ndarray, frame: Frame, look: SceneLook, table: int, objects: Sequence[int],
             table_top: float = TABLE_TOP) -> np.ndarray:
    """``rgb`` with the objects' shadow on the table, cast along the scene's light from the visible surfaces."""
    casters = np.isin(frame.seg, list(objects))
    if look.shadow_strength <= 0 or not casters.any():
        return rgb
    P = _world_points(frame, casters)
    L = np.asarray(look.lighting.direction, dtype=np.float64)
    L = L / np.linalg.norm(L)
    h = np.maximum(P[:, 2] - table_top, 0.0)
    S = P - (h / max(L[2], 1e-3))[:, None] * L          # down along the light onto the table plane
    uv = Camera(frame.intrinsics).world_to_pixel(S, frame.T_world_cam)[:, :2]
    px = look.pixel_scale(frame.rgb.shape[1])
    mask = imaging.splat(frame.seg.shape, uv, close_px=max(1, int(round(px))))
    return imaging.darken(rgb, mask, frame.seg == table, look.shadow_strength, look.shadow_blur_px * px)


def sensor_rgb(rgb: np.ndarray, look: SceneLook) -> np.ndarray:
    """The RGB sensor: colour jitter, blur, noise, then 8 bits."""
    px = look.pixel_scale(rgb.shape[1])
    out = imaging.color_jitter(rgb, look.brightness, look.contrast, look.saturation, look.hue_deg)
    out = imaging.gaussian_blur(out, look.blur_px * px)
    out = imaging.rgb_noise(out, look.rgb_noise, stream_rng(look.seed, look.index, 2))
    return imaging.to_uint8(out)


def sensor_depth(depth: np.ndarray, look: SceneLook) -> np.ndarray:
    """The depth sensor: noise, dropout behind depth edges, random hole blobs (0 or NaN)."""
    px = look.pixel_scale(depth.shape[1])
    rng = stream_rng(look.seed, look.index, 3)
    # one fixed side (left of nearer surfaces): a sensor's projector does not move between scenes
    holes = imaging.edge_dropout(depth, look.knobs.depth_edge_threshold_m, look.edge_px * px, look.edge_dropout,
                                 rng, side=1)
    holes |= imaging.blob_holes(depth.shape, look.hole_share, look.hole_px * px, rng)
    noisy = imaging.depth_noise(depth, look.depth_noise_m, rng)
    return imaging.punch_holes(noisy, holes, 0.0 if look.knobs.depth_hole_value == "zero" else math.nan)


def finish_frame(frame: Frame, look: SceneLook, table: int, objects: Sequence[int],
                 table_top: float = TABLE_TOP) -> tuple[np.ndarray, np.ndarray]:
    """The RGB (uint8) and depth (float32 m, with holes) a randomised scene writes for ``frame``."""
    rgb = textured(frame, look, table, objects)
    rgb = shadowed(rgb, frame, look, table, objects, table_top)
    return sensor_rgb(rgb, look), sensor_depth(frame.depth, look)
