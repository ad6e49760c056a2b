"""Grasp labels by antipodal analysis of the rendered masks and depth.

For every object visible in a frame, candidate grasps are lines through the
object's pixels at a set of angles. A candidate is kept when

* the object run along the line through the centre fits the gripper stroke
  (84 mm at the object's depth, plus a clearance on each side),
* both jaws land on free space: the surface under each jaw footprint lies
  below the open fingertips once the TCP has descended to grasp height, and
  is neither the hand nor outside the image,
* the object's boundary normals at the two contacts lie within 30 degrees of
  the closing axis (antipodal).

The best candidates, spread out by non-maximum suppression, become several
rectangles per object, as in Cornell. Rectangles are ``(N, 5)`` arrays
``[x, y, angle, opening, jaw]`` in pixels (qfaap.grasp's convention: angle
counter-clockwise on screen, closing direction (cos a, -sin a) in (x, y)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .camera import Camera, Frame
from .robot import GRIPPER_MAX_OPENING

JAW_SIZE = 0.020          # m, finger pad width of the xArm gripper (the rectangle's jaw side)
JAW_THICKNESS = 0.010     # m, finger thickness along the closing axis
CLEARANCE = 0.006         # m, gap left between each jaw and the object
MIN_TCP_HEIGHT = 0.007    # m above the table: closed fingertips (6 mm below the TCP) just clear it
GRASP_DEPTH = 0.020       # m, how far below the object's top the TCP goes (when the object is tall enough)
FREE_BELOW_TOP = 0.015    # m, a jaw lands on free space when the surface there is this much below the top


@dataclass
class LabelConfig:
    n_angles: int = 18
    stride: int = 2
    max_centres: int = 200
    per_object: int = 8
    min_pixels: int = 40
    max_normal_angle: float = math.radians(30)
    free_below_top: float = FREE_BELOW_TOP
    min_jaw_free: float = 1.0     # share of each jaw footprint's samples that must be free


def tcp_height(top_height: float) -> float:
    """TCP height above the table for an object whose top is ``top_height`` above it."""
    return max(MIN_TCP_HEIGHT, top_height - min(GRASP_DEPTH, 0.5 * top_height))


def rect_to_grasp(camera: Camera, frame: Frame, rect, table_top: float) -> tuple[np.ndarray, float, float]:
    """World TCP position, yaw and stroke (m) that execute an image rectangle (paper Eq. 15-17).

    The depth is the nearest surface in a 5x5 window at the centre (the top
    of what the rectangle grasps); the TCP goes :data:`GRASP_DEPTH` below it,
    never lower than :data:`MIN_TCP_HEIGHT` above the table.
    """
    x, y, angle, opening, _ = (float(v) for v in rect[:5])
    H, W = frame.depth.shape
    r0, c0 = int(round(y)), int(round(x))
    win = frame.depth[max(0, r0 - 2):min(H, r0 + 3), max(0, c0 - 2):min(W, c0 + 3)]
    z = float(win.min()) if win.size else float(frame.depth[min(max(r0, 0), H - 1), min(max(c0, 0), W - 1)])
    top, yaw, stroke = camera.grasp_to_world(x, y, angle, opening, z, frame.T_world_cam)
    pos = top.copy()
    pos[2] = table_top + tcp_height(top[2] - table_top)
    return pos, yaw, min(stroke, GRIPPER_MAX_OPENING)


def _sample(img: np.ndarray, u: np.ndarray, v: np.ndarray, fill):
    H, W = img.shape
    ui, vi = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)
    inside = (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
    out = np.full(u.shape, fill, dtype=img.dtype)
    out[inside] = img[vi[inside], ui[inside]]
    return out, inside


def _free_space(depth: np.ndarray, M: np.ndarray, z_obj: float, top_h: float, obstacle: np.ndarray | None,
                cfg: LabelConfig) -> np.ndarray:
    """Where a jaw may land: off the object and the obstacle, and deep enough below the object's top.

    The jaws need room to reach below the object's top: free space is any surface at least
    ``cfg.free_below_top`` (or half the object's height, for flat objects) deeper than that top.
    """
    free = (depth > z_obj + min(cfg.free_below_top, 0.5 * top_h)) & ~M
    if obstacle is not None:
        free &= ~obstacle
    return free


def _centres(M: np.ndarray, rng: np.random.Generator, cfg: LabelConfig) -> tuple[np.ndarray, np.ndarray]:
    """Candidate centres ``(rows, cols)``: the eroded mask on a ``cfg.stride`` grid, at most ``cfg.max_centres``."""
    import cv2

    er = cv2.erode(M.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    rows, cols = np.nonzero(er[::cfg.stride, ::cfg.stride])
    if rows.size == 0:
        rows, cols = np.nonzero(M)
    else:
        rows, cols = rows * cfg.stride, cols * cfg.stride
    if rows.size > cfg.max_centres:
        pick = rng.choice(rows.size, cfg.max_centres, replace=False)
        rows, cols = rows[pick], cols[pick]
    return rows, cols


def _object_runs(M: np.ndarray, cu: np.ndarray, cv_: np.ndarray, du: np.ndarray, dv: np.ndarray,
                 T: int) -> tuple[np.ndarray, np.ndarray]:
    """``(tp, tm)``, each ``(C, A)``: steps along +d and -d from each centre to the first pixel off the object.

    ``T + 1`` where the object runs on for all ``T`` steps.
    """
    t = np.arange(1, T + 1, dtype=np.float64)
    runs = []
    for sgn in (1.0, -1.0):
        uu = cu[:, :, None] + sgn * du[None, :, None] * t[None, None, :]
        vv = cv_[:, :, None] + sgn * dv[None, :, None] * t[None, None, :]
        on, _ = _sample(M, uu, vv, False)
        first_off = np.where(on.all(axis=2), T + 1, np.argmin(on, axis=2) + 1)  # t of the first outside pixel
        runs.append(first_off.astype(np.float64))
    return runs[0], runs[1]


def _jaws_free(free: np.ndarray, cx: np.ndarray, cy: np.ndarray, half: np.ndarray, du: np.ndarray,
               dv: np.ndarray, jaw: float, clear: float, thick: float, cfg: LabelConfig) -> np.ndarray:
    """``(C, A)``: both jaw footprints (5 points across the jaw x 4 through its thickness) land on free space.

    Every sample must be inside the image, and at least ``cfg.min_jaw_free`` of them free.
    """
    nu, nv = -dv, du                                 # in-image perpendicular of the closing axis
    across = np.linspace(-jaw / 2, jaw / 2, 5)
    through = np.linspace(0.5, clear + thick, 4)
    jaw_free = np.ones(cx.shape, dtype=bool)
    for sgn in (1.0, -1.0):
        a = (half[..., None, None] + through[None, None, None, :])  # (C, A, 1, 4)
        uu = cx[..., None, None] + sgn * du[None, :, None, None] * a + nu[None, :, None, None] * across[None, None, :, None]
        vv = cy[..., None, None] + sgn * dv[None, :, None, None] * a + nv[None, :, None, None] * across[None, None, :, None]
        f, inside = _sample(free, uu, vv, False)
        jaw_free &= inside.all(axis=(2, 3)) & ((f & inside).mean(axis=(2, 3)) >= cfg.min_jaw_free - 1e-9)
    return jaw_free


def _contact_cosines(M: np.ndarray, cx: np.ndarray, cy: np.ndarray, half: np.ndarray, du: np.ndarray,
                     dv: np.ndarray) -> np.ndarray:
    """``(C, A)``: the smaller |cos| between the mask's boundary normal at each contact and the closing axis."""
    import cv2

    blur = cv2.GaussianBlur(M.astype(np.float32), (0, 0), 1.5)
    gx = cv2.Sobel(blur, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(blur, cv2.CV_32F, 0, 1, ksize=3)
    cosines = []
    for sgn in (1.0, -1.0):
        eu = cx + sgn * du[None, :] * (half - 0.5)
        ev = cy + sgn * dv[None, :] * (half - 0.5)
        g_u, _ = _sample(gx, eu, ev, np.float32(0))
        g_v, _ = _sample(gy, eu, ev, np.float32(0))
        n = np.hypot(g_u, g_v) + 1e-9
        cosines.append(np.abs(g_u * du[None, :] + g_v * dv[None, :]) / n)
    return np.minimum(*cosines)


def _spread_out(ok: np.ndarray, score: np.ndarray, cx: np.ndarray, cy: np.ndarray, angles: np.ndarray,
                opening: np.ndarray, M: np.ndarray, jaw: float, per_object: int) -> np.ndarray:
    """Rectangles ``(N, 5)``: the best-scoring candidates, non-maximum suppressed, centred on the object."""
    ci, ai = np.nonzero(ok)
    order = np.argsort(-score[ci, ai])
    chosen: list[tuple[float, float, float, float]] = []
    for k in order:
        c, a = ci[k], ai[k]
        x, y, ang = float(cx[c, a]), float(cy[c, a]), float(angles[a])
        if any(math.hypot(x - x2, y - y2) < 0.6 * jaw and _angle_gap(ang, a2) < math.radians(20)
               for x2, y2, a2, _ in chosen):
            continue
        if not M[int(round(y)), int(round(x))]:
            continue
        chosen.append((x, y, ang, float(opening[c, a])))
        if len(chosen) >= per_object:
            break
    return np.array([[x, y, a, o, jaw] for x, y, a, o in chosen], dtype=np.float64).reshape(-1, 5)


def label_object(frame: Frame, body: int, table_depth: float, rng: np.random.Generator,
                 obstacle: np.ndarray | None = None, cfg: LabelConfig | None = None) -> np.ndarray:
    """Antipodal rectangles ``(N, 5)`` of one object (body id in the segmentation buffer)."""
    cfg = cfg or LabelConfig()
    depth = frame.depth
    M = frame.seg == body
    if M.sum() < cfg.min_pixels:
        return np.zeros((0, 5))
    z_obj = float(np.percentile(depth[M], 5))          # top surface of the object
    free = _free_space(depth, M, z_obj, table_depth - z_obj, obstacle, cfg)
    px = frame.intrinsics.fx / z_obj
    max_open = GRIPPER_MAX_OPENING * px
    clear, jaw, thick = CLEARANCE * px, JAW_SIZE * px, JAW_THICKNESS * px
    T = int(math.ceil(max_open / 2 + 2))

    rows, cols = _centres(M, rng, cfg)
    angles = -math.pi / 2 + math.pi * (np.arange(cfg.n_angles) + 0.5) / cfg.n_angles
    du, dv = np.cos(angles), -np.sin(angles)                      # closing direction in (u, v)
    cu = cols[:, None].astype(np.float64)
    cv_ = rows[:, None].astype(np.float64)
    tp, tm = _object_runs(M, cu, cv_, du, dv, T)     # edges at +tp and -tm (first pixels off the object)
    width = tp + tm - 1.0                            # object pixels across
    opening = width + 2 * clear
    ok = (tp <= T) & (tm <= T) & (opening <= max_open)
    shift = (tp - tm) / 2.0                          # re-centre on the run's middle
    cx = cu + du[None, :] * shift
    cy = cv_ + dv[None, :] * shift
    half = (tp + tm) / 2.0                           # centre to edge
    ok &= _jaws_free(free, cx, cy, half, du, dv, jaw, clear, thick, cfg)
    if not ok.any():
        return np.zeros((0, 5))
    # antipodality: mask boundary normals at both contacts against the closing axis
    cos_min = _contact_cosines(M, cx, cy, half, du, dv)
    ok &= cos_min >= math.cos(cfg.max_normal_angle)
    if not ok.any():
        return np.zeros((0, 5))
    score = cos_min + 0.3 * (1.0 - opening / max_open)
    return _spread_out(ok, score, cx, cy, angles, opening, M, jaw, cfg.per_object)


def _angle_gap(a: float, b: float) -> float:
    d = (a - b + math.pi / 2) % math.pi - math.pi / 2
    return abs(d)


def label_frame(frame: Frame, bodies: list[int], table_depth: float, rng: np.random.Generator,
                obstacle: np.ndarray | None = None, cfg: LabelConfig | None = None) -> dict[int, np.ndarray]:
    """Rectangles per object body for every body in ``bodies``.

    An object that gets none under ``cfg`` is labelled again with relaxed
    limits (normals within 45 degrees, jaws 8 mm below its top). An object
    hemmed in by taller neighbours or cut by the image border can still end
    with none.
    """
    cfg = cfg or LabelConfig()
    relaxed = LabelConfig(**{**cfg.__dict__, "max_normal_angle": math.radians(45), "free_below_top": 0.008,
                             "n_angles": 24})
    # No pass lets the jaws touch a neighbour: measured with the free gripper, such grasps on
    # hemmed-in objects lifted 0 of 12 times, so those objects stay unlabelled.
    out = {}
    for b in bodies:
        rects = np.zeros((0, 5))
        for c in (cfg, relaxed):
            rects = label_object(frame, b, table_depth, rng, obstacle, c)
            if len(rects):
                break
        out[b] = rects
    return out
