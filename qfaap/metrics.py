"""Evaluation metrics: the rectangle metric (O-ACC) and the patch quality metric (Q-ACC).

O-ACC follows GG-CNN / GR-ConvNet: a predicted grasp matches a ground-truth
rectangle when their angles differ by at most 30 degrees (modulo 180) and
their IoU is strictly above 0.25; an image is a success when any of its top-k
predictions matches any of its ground-truth rectangles. IoU is the exact area
of the polygon intersection (OpenCV's rotated-rectangle intersection), not a
rasterisation.
"""

from __future__ import annotations

import math
from typing import Sequence

import cv2
import numpy as np

from .grasp import as_rects, fold_angle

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


def grasp_success(pred, gt, **thresholds) -> bool:
    """True when any predicted grasp (top-k rows) matches any ground-truth rectangle."""
    return bool(match_matrix(pred, gt, **thresholds).any())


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
