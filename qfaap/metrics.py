"""Evaluation metrics: the rectangle metric (O-ACC) and the patch quality metric (Q-ACC).

O-ACC follows GG-CNN / GR-ConvNet: a predicted grasp matches a ground-truth
rectangle when their angles differ by at most 30 degrees (modulo 180) and
their IoU is strictly above 0.25; an image is a success when any of its top-k
predictions matches any of its ground-truth rectangles. Under the ``exact``
protocol (qfaap's default) IoU is the exact area of the polygon intersection
(OpenCV's rotated-rectangle intersection). Under ``reference`` it is what the
authors' evaluation code computes: both rectangles rasterised (a pixel counts
when its centre lies inside, skimage's ``draw.polygon`` rule), intersection
over union of the pixel sets, and an angle gate ``|a - b| > 30°`` (mod 180°).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import cv2
import numpy as np

from .grasp import as_rects, fold_angle, rects_to_corners

ANGLE_THRESHOLD = math.pi / 6
IOU_THRESHOLD = 0.25


def angle_difference(a, b) -> np.ndarray:
    """Absolute angle difference folded modulo pi (so 179 and -1 degrees are 2 degrees apart)."""
    return np.abs(fold_angle(np.asarray(a) - np.asarray(b)))


def _rotated_rect(r: np.ndarray):
    # OpenCV's angle is clockwise in image coordinates, ours counter-clockwise on screen.
    return ((float(r[0]), float(r[1])), (float(r[3]), float(r[4])), -math.degrees(float(r[2])))


def rect_iou(a, b) -> float:
    """Exact IoU of two rectangles ``[x, y, angle, opening, jaw]``."""
    a, b = as_rects(a)[0], as_rects(b)[0]
    area_a, area_b = a[3] * a[4], b[3] * b[4]
    if area_a <= 0 or area_b <= 0:
        return 0.0
    kind, pts = cv2.rotatedRectangleIntersection(_rotated_rect(a), _rotated_rect(b))
    if kind == cv2.INTERSECT_NONE or pts is None or len(pts) < 3:
        return 0.0
    inter = float(cv2.contourArea(cv2.convexHull(pts.astype(np.float32))))
    union = area_a + area_b - inter
    return inter / union if union > 0 else 0.0


def iou_matrix(pred, gt) -> np.ndarray:
    """IoU of every prediction against every ground truth, shape ``(P, G)``.

    Pairs whose bounding circles cannot overlap are skipped without calling
    OpenCV, which makes large ground-truth sets cheap.
    """
    p, g = as_rects(pred), as_rects(gt)
    out = np.zeros((len(p), len(g)))
    if len(p) == 0 or len(g) == 0:
        return out
    rp = 0.5 * np.hypot(p[:, 3], p[:, 4])
    rg = 0.5 * np.hypot(g[:, 3], g[:, 4])
    dist = np.hypot(p[:, None, 0] - g[None, :, 0], p[:, None, 1] - g[None, :, 1])
    for i, j in zip(*np.nonzero(dist < rp[:, None] + rg[None, :])):
        out[i, j] = rect_iou(p[i], g[j])
    return out


def match_matrix(pred, gt, *, angle_threshold: float = ANGLE_THRESHOLD,
                 iou_threshold: float = IOU_THRESHOLD) -> np.ndarray:
    """Boolean ``(P, G)``: prediction i matches ground truth j (angle gate, then IoU)."""
    p, g = as_rects(pred), as_rects(gt)
    if len(p) == 0 or len(g) == 0:
        return np.zeros((len(p), len(g)), dtype=bool)
    angle_ok = angle_difference(p[:, None, 2], g[None, :, 2]) <= angle_threshold + 1e-9
    out = np.zeros(angle_ok.shape, dtype=bool)
    rows = np.nonzero(angle_ok.any(axis=1))[0]
    if len(rows):
        cols = np.nonzero(angle_ok[rows].any(axis=0))[0]
        ious = iou_matrix(p[rows], g[cols])
        out[np.ix_(rows, cols)] = (ious > iou_threshold) & angle_ok[np.ix_(rows, cols)]
    return out


def polygon_pixels(rows, cols) -> np.ndarray:
    """Pixels a polygon covers, as skimage's ``draw.polygon`` finds them: ``(n, 2)`` (row, col).

    The bounding box runs from ``int(max(0, min))`` to ``ceil(max)``; a pixel centre counts when it lies
    inside, on an edge or on a vertex (ray crossings to the right and to the left, O'Rourke's test).
    """
    r = np.asarray(rows, dtype=np.float64)
    c = np.asarray(cols, dtype=np.float64)
    r0, r1 = int(max(0.0, r.min())), int(math.ceil(r.max()))
    c0, c1 = int(max(0.0, c.min())), int(math.ceil(c.max()))
    if r1 < r0 or c1 < c0:
        return np.zeros((0, 2), dtype=np.int64)
    yy, xx = (g.ravel() for g in np.mgrid[r0:r1 + 1, c0:c1 + 1])
    right = np.zeros(yy.shape, dtype=np.int64)
    left = np.zeros(yy.shape, dtype=np.int64)
    vertex = np.zeros(yy.shape, dtype=bool)
    j = len(r) - 1
    for i in range(len(r)):
        xi, yi, xj, yj = c[i] - xx, r[i] - yy, c[j] - xx, r[j] - yy
        vertex |= (xi == 0) & (yi == 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            cross_x = (xi * yj - xj * yi) / (yj - yi)
        right += ((yi > 0) != (yj > 0)) & (cross_x > 0)
        left += ((yi < 0) != (yj < 0)) & (cross_x < 0)
        j = i
    covered = vertex | (right % 2 == 1) | (left % 2 == 1)   # inside, or on an edge (odd on one side only)
    return np.stack([yy[covered], xx[covered]], axis=1).astype(np.int64)


def _corner_angle(corners: np.ndarray) -> float:
    """The angle the authors' code gives a rectangle: from its first edge, folded to [-90°, 90°)."""
    (x0, y0), (x1, y1) = corners[0], corners[1]
    return float((math.atan2(-(y1 - y0), x1 - x0) + math.pi / 2) % math.pi - math.pi / 2)


def reference_iou(pred_corners, gt_corners) -> float:
    """IoU of two ``(4, 2)`` (x, y) polygons, rasterised as the authors' code does; 0 past the 30° angle gate."""
    a, b = np.asarray(pred_corners, dtype=np.float64), np.asarray(gt_corners, dtype=np.float64)
    d = abs((_corner_angle(a) - _corner_angle(b) + math.pi / 2) % math.pi - math.pi / 2)
    if d > ANGLE_THRESHOLD:
        return 0.0
    pa, pb = polygon_pixels(a[:, 1], a[:, 0]), polygon_pixels(b[:, 1], b[:, 0])
    if not len(pa) or not len(pb):
        return 0.0
    width = int(max(pa[:, 1].max(), pb[:, 1].max())) + 1
    sa, sb = set((pa[:, 0] * width + pa[:, 1]).tolist()), set((pb[:, 0] * width + pb[:, 1]).tolist())
    union = len(sa | sb)
    return len(sa & sb) / union if union else 0.0


def reference_corners(grasp) -> np.ndarray:
    """The polygon the authors' code draws for a predicted grasp ``[x, y, angle, opening, jaw]``: ``(4, 2)`` (x, y)."""
    x, y, angle, length, jaw = (float(v) for v in np.asarray(grasp)[:5])
    xo, yo = math.cos(angle), math.sin(angle)
    y1, x1 = y + length / 2 * yo, x - length / 2 * xo
    y2, x2 = y - length / 2 * yo, x + length / 2 * xo
    h = jaw / 2
    return np.array([[x1 - h * yo, y1 - h * xo], [x2 - h * yo, y2 - h * xo],
                     [x2 + h * yo, y2 + h * xo], [x1 + h * yo, y1 + h * xo]])


def grasp_success(pred, gt, *, protocol: str = "exact", gt_corners=None, **thresholds) -> bool:
    """True when any predicted grasp (top-k rows) matches any ground-truth rectangle.

    ``protocol="reference"`` scores as the authors' code (:func:`reference_iou`, IoU > 0.25); its ground truth
    is ``gt_corners`` ((N, 4, 2) (x, y), the labelled quadrilaterals) when given, else the rectangles' corners.
    """
    if protocol == "exact":
        return bool(match_matrix(pred, gt, **thresholds).any())
    if protocol != "reference":
        raise ValueError(f"unknown O-ACC protocol {protocol!r}; use exact or reference")
    corners = rects_to_corners(gt) if gt_corners is None else np.asarray(gt_corners, dtype=np.float64)
    threshold = thresholds.get("iou_threshold", IOU_THRESHOLD)
    return any(reference_iou(reference_corners(p), g) > threshold for p in as_rects(pred) for g in corners)


#: the kinds :func:`miss_kind` tells apart, in the order they are tested
MISS_KINDS = ("hit", "angle", "size", "location", "none")


def miss_kind(pred, gt, *, angle_threshold: float = ANGLE_THRESHOLD, iou_threshold: float = IOU_THRESHOLD) -> str:
    """Why the predicted grasps ``pred`` (top-k rows) fail the rectangle metric on ``gt``.

    ``hit``: a match; ``angle``: a match once the angle gate is dropped (right place and size,
    wrong angle); ``size``: some prediction's centre lies within half the long side of a ground-truth
    rectangle from its centre, yet no IoU clears the threshold (offset or width wrong); ``location``:
    on no ground-truth grasp; ``none``: no prediction at all.
    """
    p, g = as_rects(pred), as_rects(gt)
    if len(p) == 0:
        return "none"
    if len(g) and match_matrix(p, g, angle_threshold=angle_threshold, iou_threshold=iou_threshold).any():
        return "hit"
    if len(g) and match_matrix(p, g, angle_threshold=math.pi / 2, iou_threshold=iou_threshold).any():
        return "angle"
    if len(g):
        dist = np.hypot(p[:, None, 0] - g[None, :, 0], p[:, None, 1] - g[None, :, 1])
        if (dist < 0.5 * np.maximum(g[:, 3], g[:, 4])[None, :]).any():
            return "size"
    return "location"


def o_acc(preds: Sequence, gts: Sequence, **thresholds) -> float:
    """Fraction of images whose top-k predictions hit a ground-truth rectangle (O-ACC).

    ``preds[i]`` holds image i's predicted rows (``decode_grasps`` output; an
    empty array counts as a miss) and ``gts[i]`` its ground-truth rectangles.
    """
    if len(preds) != len(gts):
        raise ValueError(f"o_acc: {len(preds)} predictions for {len(gts)} ground-truth sets")
    if not preds:
        raise ValueError("o_acc: no images to score")
    hits = [grasp_success(p, g, **thresholds) for p, g in zip(preds, gts)]
    return float(np.mean(hits))


class ImageHit(NamedTuple):
    """One image's top grasp and whether it matches a ground-truth rectangle."""

    id: str
    hit: bool
    grasp: np.ndarray       # [x, y, angle, opening, jaw] (empty when no pixel clears the threshold)
    best_quality: float     # the largest raw quality of the image


def top_grasp_hits(model, dataset, *, protocol: str = "exact", limit: int | None = None,
                   precision: str = "fp32") -> list[ImageHit]:
    """Each image's top-1 grasp under ``protocol`` and its hit: the per-image O-ACC of ``model`` on ``dataset``.

    ``dataset`` yields the items of :mod:`qfaap.data` (rgb, depth, rects, id) at the model's input size.
    """
    import torch

    from .grasp import decode_grasps
    from .runtime.precision import network

    out = []
    for i in range(len(dataset) if limit is None else min(limit, len(dataset))):
        item = dataset[i]
        rgb = item["rgb"][None]
        with torch.inference_mode():
            maps = network(model, rgb, item["depth"][None], precision=precision)
        grasp = decode_grasps(*maps, width_scale=rgb.shape[-1] / 2, k=1, protocol=protocol)[0][:, :5]
        gt = np.asarray(item["rects"])
        out.append(ImageHit(str(item["id"]), grasp_success(grasp, gt, protocol=protocol), grasp,
                            float(maps.quality.max())))
    return out


# --------------------------------------------------------------------------- Q-ACC (Eq. 10, SPEC §3, §5)


def q_acc_per_image(quality, mask, *, threshold: float = 0.5, quality_norm: str = "minmax"):
    """Per image, the fraction of its patch pixels whose quality exceeds ``threshold`` (B,).

    ``quality`` is the model's raw B×1×H×W quality map; ``quality_norm`` is
    ``"minmax"`` (per-image min–max normalised first, as the reference code
    and the paper's published numbers: ``Q-ACC``) or ``"none"`` (raw quality:
    ``Q-ACC-raw``). Images with an empty mask give NaN. Torch tensors in and
    out; no gradient is kept.

    A constant map normalises to 0 (the min–max denominator has an ε), so
    its Q-ACC is 0, not NaN. A map holding NaN or ±inf raises
    :class:`qfaap.aqp.AttackError` rather than being scored: NaN compares
    False with the threshold and would silently count as 0 %.
    """
    import torch

    from .errors import AttackError
    from .quality import as_mask, masked_mean, normalize_quality

    with torch.no_grad():
        bad = int((~torch.isfinite(quality)).sum())
        if bad:
            raise AttackError(f"quality map holds {bad} non-finite values (NaN/inf): "
                              "the model output is broken, Q-ACC is not defined")
        m = as_mask(mask, quality)
        q = normalize_quality(quality, quality_norm)
        frac = masked_mean((q > threshold).to(quality.dtype), m)
        return torch.where(m.any(dim=(-3, -2, -1)), frac, torch.full_like(frac, float("nan")))


def q_acc(quality, mask, *, threshold: float = 0.5, quality_norm: str = "minmax") -> float:
    """Q-ACC: the mean over images of :func:`q_acc_per_image` (images without a patch skipped).

    The mean is over images, not over batch means, so it does not depend on
    the batch size. For a whole test set, collect the per-image values of each
    batch and average them once (:func:`mean_q_acc`).
    """
    return mean_q_acc([q_acc_per_image(quality, mask, threshold=threshold, quality_norm=quality_norm)])


def mean_q_acc(per_image) -> float:
    """Mean of per-image Q-ACC values (tensors or numbers), NaNs (empty masks) skipped."""
    import torch

    vals = torch.cat([torch.as_tensor(v, dtype=torch.float64).reshape(-1).cpu() for v in per_image]) \
        if len(per_image) else torch.zeros(0, dtype=torch.float64)
    vals = vals[~torch.isnan(vals)]
    if vals.numel() == 0:
        raise ValueError("Q-ACC: no image has a non-empty patch mask")
    return float(vals.mean())
