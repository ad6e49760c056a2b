"""Procedural 2-D hand silhouettes placed touching an object (SPEC §13).

A hand is a union of simple shapes in a local frame whose +x axis points along
the fingers, with the palm length L as unit: a palm ellipse, four finger
capsules and a thumb capsule whose lengths follow a posture (open, relaxed,
pointing, pinch, fist), and a long forearm capsule that runs out of the image.
Each silhouette gets a random scale, rotation and posture, and is placed so
that its extreme point towards the object lies exactly on a contact point,
the whole hand on the outer side: at a jaw end of one of the image's grasp
rectangles (:func:`rect_approaches`: where a gripper finger would close, so
the hand touches the object at a graspable spot, the hazardous case), or on
a side of a box (:func:`box_approaches`). It touches (or stops ``gap``
pixels short) without covering the target. Everything is rendered for the whole batch at once from distance tests on
the pixel grid (no per-sample Python loop).

Drawing (:func:`sample_hand_params`) and rendering (:func:`render_hand_masks`)
are separate so that an evaluation can fix one table of hands for its test set.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import torch
from torch import Tensor

from ..errors import AttackError

# Finger extension (fraction of full length) per posture, columns: thumb, index, middle, ring, little.
POSTURES = ("open", "relaxed", "pointing", "pinch", "fist")
_EXTENSION = (
    (1.00, 1.00, 1.00, 1.00, 1.00),
    (0.75, 0.85, 0.85, 0.80, 0.75),
    (0.45, 1.00, 0.30, 0.30, 0.30),
    (0.90, 0.70, 0.45, 0.40, 0.40),
    (0.40, 0.30, 0.30, 0.30, 0.30),
)
# Local-frame geometry in palm lengths: finger base (x, y), full length, radius, splay angle (rad).
_FINGERS = (
    # thumb: from the side of the palm, angled out (y sign flips with handedness)
    (0.05, 0.38, 0.60, 0.11, 1.05),
    (0.45, 0.27, 0.75, 0.085, 0.12),
    (0.48, 0.09, 0.85, 0.09, 0.03),
    (0.46, -0.09, 0.80, 0.085, -0.05),
    (0.40, -0.26, 0.62, 0.075, -0.15),
)
_PALM_AXES = (0.50, 0.42)          # semi-axes along / across the fingers
_FOREARM = (-0.30, -8.0, 0.34)     # start x, end x (long enough to leave the image), radius


class HandParams(NamedTuple):
    """Random hand draws, one row per sample (all float tensors of length n unless noted)."""

    size: Tensor       # palm length as a fraction of min(H, W)
    jitter: Tensor     # rotation of the pointing direction off the box normal (rad)
    posture: Tensor    # long, index into POSTURES
    wiggle: Tensor     # n×5 per-finger extension noise
    handed: Tensor     # +1 or -1: which side the thumb is on
    side_score: Tensor # n×4 random tie-breaks for the box side the hand approaches
    along: Tensor      # contact position along that side, in [0, 1]
    gap: Tensor        # pixels between the hand and the box (0 = touching)
    free_xy: Tensor    # n×2 fractions: contact point when an image has no box
    free_dir: Tensor   # approach angle when an image has no box (rad)
    pick: Tensor       # which of the image's grasp rectangles the hand touches, a fraction in [0, 1)

    @property
    def rows(self) -> int:
        """Number of hands (``len()`` stays the tuple's field count)."""
        return int(self.size.shape[0])

    def select(self, index: Tensor | slice) -> "HandParams":
        return HandParams(*(t[index] for t in self))

    def to(self, device: torch.device | str) -> "HandParams":
        return HandParams(*(t.to(device) for t in self))


def sample_hand_params(
    n: int,
    *,
    size_range: tuple[float, float] = (0.15, 0.30),
    max_jitter_deg: float = 30.0,
    max_gap_px: float = 0.0,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> HandParams:
    """Draw ``n`` hands: palm length uniform in ``size_range`` (fraction of the image side)."""
    lo, hi = size_range
    if not (0 < lo <= hi):
        raise AttackError(f"size_range must satisfy 0 < low <= high, got {size_range}")
    if max_gap_px < 0:
        raise AttackError(f"max_gap_px must be >= 0, got {max_gap_px}")
    if n < 0:
        raise AttackError(f"number of hands must be >= 0, got {n}")
    g = generator
    gd = g.device if g is not None else torch.device("cpu")

    def u(*shape: int) -> Tensor:
        return torch.rand(*shape, generator=g, device=gd)

    params = HandParams(
        size=lo + (hi - lo) * u(n),
        jitter=(2 * u(n) - 1) * math.radians(max_jitter_deg),
        posture=torch.randint(len(POSTURES), (n,), generator=g, device=gd),
        wiggle=(2 * u(n, 5) - 1) * 0.1,
        handed=torch.where(u(n) < 0.5, -1.0, 1.0),
        side_score=u(n, 4),
        along=0.15 + 0.7 * u(n),
        gap=max_gap_px * u(n),
        free_xy=0.2 + 0.6 * u(n, 2),
        free_dir=2 * math.pi * u(n),
        pick=u(n),
    )
    return params.to(device) if device is not None else params


def rect_boxes(rects: Sequence[Tensor], device: torch.device | str | None = None) -> Tensor:
    """Axis-aligned (x0, y0, x1, y1) box around each image's grasp rectangles (B×4; NaN if none).

    ``rects`` is one (N_i, 5) [x, y, angle, opening, jaw] tensor per image, as
    ``collate_grasp_batch`` returns them. For a single-object image the union
    stands in for the object's extent (in clutter it spans several objects:
    use :func:`rect_approaches` there).
    """
    b = len(rects)
    dev = torch.device(device) if device is not None else (rects[0].device if b else torch.device("cpu"))
    if b == 0:
        return torch.zeros(0, 4, device=dev)
    counts = torch.tensor([int(r.shape[0]) for r in rects], device=dev)
    allr = torch.cat([torch.as_tensor(r, dtype=torch.float32).reshape(-1, 5).to(dev) for r in rects])
    idx = torch.repeat_interleave(torch.arange(b, device=dev), counts)
    a, o, j = allr[:, 2], allr[:, 3], allr[:, 4]
    ex = 0.5 * ((o * torch.cos(a)).abs() + (j * torch.sin(a)).abs())
    ey = 0.5 * ((o * torch.sin(a)).abs() + (j * torch.cos(a)).abs())
    lo = torch.stack([allr[:, 0] - ex, allr[:, 1] - ey], 1)
    hi = torch.stack([allr[:, 0] + ex, allr[:, 1] + ey], 1)
    box_lo = torch.full((b, 2), float("inf"), device=dev).scatter_reduce(
        0, idx[:, None].expand(-1, 2), lo, reduce="amin")
    box_hi = torch.full((b, 2), float("-inf"), device=dev).scatter_reduce(
        0, idx[:, None].expand(-1, 2), hi, reduce="amax")
    boxes = torch.cat([box_lo, box_hi], 1)
    return torch.where((counts > 0)[:, None], boxes, torch.full_like(boxes, float("nan")))


def _hand_primitives(params: HandParams) -> tuple[Tensor, Tensor, Tensor]:
    """Capsules (n×K×2 start, n×K×2 end, n×K radius) in palm lengths, local frame."""
    n = params.rows
    dev = params.size.device
    fingers = torch.tensor(_FINGERS, device=dev)
    ext = torch.tensor(_EXTENSION, device=dev)[params.posture] + params.wiggle  # n×5
    ext = ext.clamp(0.2, 1.0)
    hy = params.handed.view(n, 1)
    base_x = fingers[:, 0].expand(n, 5)
    base_y = fingers[:, 1] * torch.cat([hy, torch.ones(n, 4, device=dev)], 1)
    splay = fingers[:, 4] * torch.cat([hy, torch.ones(n, 4, device=dev)], 1)
    # pinch: the thumb tip swings towards the index tip
    pinch = (params.posture == POSTURES.index("pinch")).view(n, 1)
    splay = torch.where(pinch & (torch.arange(5, device=dev) == 0), splay * 0.45, splay)
    length = fingers[:, 2] * ext
    start = torch.stack([base_x, base_y], -1)
    end = start + length[..., None] * torch.stack([torch.cos(splay), torch.sin(splay)], -1)
    radius = fingers[:, 3].expand(n, 5)
    f0, f1, fr = _FOREARM
    arm_s = torch.tensor([f0, 0.0], device=dev).expand(n, 1, 2)
    arm_e = torch.tensor([f1, 0.0], device=dev).expand(n, 1, 2)
    starts = torch.cat([start, arm_s], 1)
    ends = torch.cat([end, arm_e], 1)
    radii = torch.cat([radius, torch.full((n, 1), fr, device=dev)], 1)
    return starts, ends, radii


def _support(starts: Tensor, ends: Tensor, radii: Tensor, w: Tensor) -> Tensor:
    """The hand's extreme point along local direction ``w`` (n×2, unit), n×2."""
    ps = (starts * w[:, None]).sum(-1)
    pe = (ends * w[:, None]).sum(-1)
    tip = torch.where((pe >= ps)[..., None], ends, starts) + radii[..., None] * w[:, None]
    a, b = _PALM_AXES
    scale = torch.tensor([a * a, b * b], device=w.device)
    palm = w * scale / torch.sqrt((w * w * scale).sum(-1, keepdim=True))
    cand = torch.cat([tip, palm[:, None]], 1)  # n×(K+1)×2
    best = (cand * w[:, None]).sum(-1).argmax(1)
    return cand[torch.arange(cand.shape[0], device=w.device), best]


class Approaches(NamedTuple):
    """Candidate contacts per image: points (n×K×2, pixels, x/y) and outward unit normals (n×K×2).

    A hand touches the chosen point from the side its normal points to; NaN
    rows are unusable candidates.
    """

    points: Tensor
    normals: Tensor


def box_approaches(boxes: Tensor, along: Tensor, height: int, width: int) -> Approaches:
    """The four sides of n×4 (x0, y0, x1, y1) boxes, clipped to the frame, at fraction ``along`` of each side."""
    x0, x1 = boxes[:, 0].clamp(0, width), boxes[:, 2].clamp(0, width)
    y0, y1 = boxes[:, 1].clamp(0, height), boxes[:, 3].clamp(0, height)
    ym, xm = y0 + along * (y1 - y0), x0 + along * (x1 - x0)
    points = torch.stack([torch.stack([x0, ym], 1), torch.stack([x1, ym], 1),
                          torch.stack([xm, y0], 1), torch.stack([xm, y1], 1)], 1)
    normals = torch.tensor([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]], device=boxes.device)
    return Approaches(points, normals.expand(boxes.shape[0], 4, 2))


def rect_approaches(rects: Sequence[Tensor], pick: Tensor, device: torch.device | str | None = None) -> Approaches:
    """The two jaw ends of one grasp rectangle per image (number ⌊pick·N_i⌋): where a gripper finger would go.

    A grasp rectangle spans its object along the opening axis and its jaws
    close on free space (SPEC §10), so a hand there touches the object at a
    graspable spot without lying on it. Images without rectangles get NaN.
    """
    b = len(rects)
    dev = torch.device(device) if device is not None else (rects[0].device if b else torch.device("cpu"))
    counts = torch.tensor([int(r.shape[0]) for r in rects], device=dev, dtype=torch.long)
    allr = torch.cat([torch.as_tensor(r, dtype=torch.float32).reshape(-1, 5).to(dev) for r in rects]) if b \
        else torch.zeros(0, 5, device=dev)
    nan = torch.full((b, 2, 2), float("nan"), device=dev)
    if allr.shape[0] == 0:
        return Approaches(nan, nan.clone())
    first = torch.cumsum(counts, 0) - counts
    k = (pick.to(dev) * counts).floor().long().clamp(max=(counts - 1).clamp(min=0))
    r = allr[(first + k).clamp(max=allr.shape[0] - 1)]
    axis = torch.stack([torch.cos(r[:, 2]), -torch.sin(r[:, 2])], 1)  # opening axis on screen
    half = 0.5 * r[:, 3:4] * axis
    points = torch.stack([r[:, :2] + half, r[:, :2] - half], 1)
    normals = torch.stack([axis, -axis], 1)
    ok = (counts > 0).view(b, 1, 1)
    return Approaches(torch.where(ok, points, nan), torch.where(ok, normals, nan))


def _room(points: Tensor, normals: Tensor, height: int, width: int) -> Tensor:
    """Distance from each point along its normal to the frame border (negative outside the frame)."""
    big = torch.full_like(points[..., 0], float("inf"))
    px, py, nx, ny = points[..., 0], points[..., 1], normals[..., 0], normals[..., 1]
    rx = torch.where(nx > 1e-6, (width - px) / nx, torch.where(nx < -1e-6, px / -nx, big))
    ry = torch.where(ny > 1e-6, (height - py) / ny, torch.where(ny < -1e-6, py / -ny, big))
    inside = (px >= 0) & (px <= width) & (py >= 0) & (py <= height)
    return torch.where(inside, torch.minimum(rx, ry), -torch.ones_like(px))


def render_hand_masks(params: HandParams, targets: Tensor | Approaches | None, height: int, width: int) -> Tensor:
    """Boolean n×1×H×W hand-and-forearm masks, each touching its image's target.

    ``targets``: n×4 boxes (x0, y0, x1, y1; ``rect_boxes``), candidate contacts
    (:class:`Approaches`, e.g. :func:`rect_approaches`), or None. The hand
    takes a candidate with room for it towards the frame (random among those;
    else the roomiest) and ends exactly there, on the outer side. Images
    without a usable target get a hand at a random point from a random
    direction.
    """
    n = params.rows
    dev = params.size.device
    side_px = float(min(height, width))
    L = params.size * side_px  # palm length in pixels
    if targets is None:
        targets = torch.full((n, 4), float("nan"), device=dev)
    if isinstance(targets, Tensor):
        if tuple(targets.shape) != (n, 4):
            raise AttackError(f"boxes must be {n}×4 (x0, y0, x1, y1), got {tuple(targets.shape)}")
        targets = box_approaches(targets.to(dev, torch.float32), params.along, height, width)
    points, normals = targets.points.to(dev, torch.float32), targets.normals.to(dev, torch.float32)
    k = points.shape[1]
    if points.shape[0] != n or k > params.side_score.shape[1]:
        raise AttackError(f"targets must hold at most {params.side_score.shape[1]} candidates for {n} hands, "
                          f"got shape {tuple(points.shape)}")
    usable = ~torch.isnan(points).any(-1) & ~torch.isnan(normals).any(-1)
    room = torch.nan_to_num(_room(points, normals, height, width), nan=-1.0)
    score = params.side_score[:, :k] + 2.0 * (room >= L[:, None]).float() + 1e-3 * room.clamp(max=side_px) / side_px
    score = torch.where(usable, score, torch.full_like(score, float("-inf")))
    choice = score.argmax(1)
    rows = torch.arange(n, device=dev)
    contact, normal = points[rows, choice], normals[rows, choice]
    missing = ~usable.any(1)
    free = params.free_xy * torch.tensor([width, height], device=dev, dtype=torch.float32)
    free_normal = torch.stack([torch.cos(params.free_dir), torch.sin(params.free_dir)], 1)
    contact = torch.where(missing[:, None], free, contact)
    normal = torch.where(missing[:, None], free_normal, normal)

    # Pointing direction u: into the box (−normal), rotated by the jitter; v ⟂ u.
    ang = torch.atan2(-normal[:, 1], -normal[:, 0]) + params.jitter
    u = torch.stack([torch.cos(ang), torch.sin(ang)], 1)
    v = torch.stack([-u[:, 1], u[:, 0]], 1)
    starts, ends, radii = _hand_primitives(params)
    # −normal in the local (u, v) frame: the direction in which the hand must end at the box.
    w = torch.stack([(-normal * u).sum(1), (-normal * v).sum(1)], 1)
    ext_local = _support(starts, ends, radii, w)
    ext_img = (ext_local[:, :1] * u + ext_local[:, 1:] * v) * L[:, None]
    origin = contact + params.gap[:, None] * normal - ext_img

    ys = torch.arange(height, device=dev, dtype=torch.float32) + 0.5
    xs = torch.arange(width, device=dev, dtype=torch.float32) + 0.5
    px = xs.view(1, 1, width) - origin[:, 0].view(n, 1, 1)
    py = ys.view(1, height, 1) - origin[:, 1].view(n, 1, 1)
    lx = (px * u[:, 0].view(n, 1, 1) + py * u[:, 1].view(n, 1, 1)) / L.view(n, 1, 1)
    ly = (px * v[:, 0].view(n, 1, 1) + py * v[:, 1].view(n, 1, 1)) / L.view(n, 1, 1)
    a, b = _PALM_AXES
    inside = (lx / a) ** 2 + (ly / b) ** 2 <= 1.0
    for k in range(starts.shape[1]):  # K = 6 shapes, not samples: each step covers the whole batch
        sx, sy = starts[:, k, 0].view(n, 1, 1), starts[:, k, 1].view(n, 1, 1)
        dx, dy = (ends[:, k, 0] - starts[:, k, 0]).view(n, 1, 1), (ends[:, k, 1] - starts[:, k, 1]).view(n, 1, 1)
        h = (((lx - sx) * dx + (ly - sy) * dy) / (dx * dx + dy * dy)).clamp(0, 1)
        d2 = (lx - sx - h * dx) ** 2 + (ly - sy - h * dy) ** 2
        inside |= d2 <= radii[:, k].view(n, 1, 1) ** 2
    return inside.unsqueeze(1)


def hand_masks(
    n: int,
    height: int,
    width: int,
    boxes: Tensor | None = None,
    *,
    generator: torch.Generator | None = None,
    **sample_kw,
) -> Tensor:
    """Draw and render ``n`` hand masks in one call (see :func:`sample_hand_params`)."""
    dev = boxes.device if boxes is not None else None
    return render_hand_masks(sample_hand_params(n, generator=generator, device=dev, **sample_kw),
                             boxes, height, width)


# --------------------------------------------------------------------------- one entry point for both shapes

MASK_SHAPES = ("square", "hand")


def draw_placements(kind: str, n: int, *, generator: torch.Generator | None = None,
                    scale_range: tuple[float, float] = (0.1, 1.0),
                    device: torch.device | str | None = None):
    """A table of ``n`` random placements: squares (:class:`~qfaap.aqp.Placement`) or hands (:class:`HandParams`)."""
    from .patch import sample_placements

    if kind == "square":
        return sample_placements(n, scale_range=scale_range, generator=generator, device=device)
    if kind == "hand":
        return sample_hand_params(n, generator=generator, device=device)
    raise AttackError(f"mask shape must be one of {', '.join(MASK_SHAPES)}, got {kind!r}")


def place_patch(images: Tensor, patch: Tensor, rows, rects: Sequence[Tensor] | None = None
                ) -> tuple[Tensor, Tensor]:
    """Paste ``patch`` per placement ``rows`` (one per image): ``(patched, mask)``.

    Squares: the patch scaled and placed (:func:`~qfaap.aqp.apply_patch`).
    Hands: a silhouette at a jaw end of one of the image's grasp rectangles
    (``rects``, as collated; None places it freely), filled with the frame-sized patch as the
    policy does at run time (:func:`~qfaap.aqp.paste_in_mask`).
    """
    from .patch import Placement, apply_patch, paste_in_mask

    if isinstance(rows, Placement):
        return apply_patch(images, patch, rows)
    if isinstance(rows, HandParams):
        rows = rows.to(images.device)
        targets = rect_approaches(rects, rows.pick, device=images.device) if rects is not None else None
        mask = render_hand_masks(rows, targets, images.shape[-2], images.shape[-1])
        return paste_in_mask(images, patch, mask), mask
    raise AttackError(f"placement rows must be a Placement or HandParams, got {type(rows).__name__}")
