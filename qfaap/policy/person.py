"""The person in a real tabletop RGB-D frame: fingers, hand and forearm, whatever their colour.

Skin colour misses what a real camera sees of an arm (an over-exposed forearm is white, a sleeve any colour)
and marks a wooden table, so the default segmenter of recorded frames (``--segmenter person``) reads the
scene instead, in named steps (numpy in, numpy out):

1. :func:`table_heights`: the table plane fitted to the depth (:func:`qfaap.policy.tabletop.fit_table_plane`)
   and every pixel's height above it;
2. :func:`reaching_in`: what stands above the table and reaches the edge of the view (directly, or through
   depth the camera could not measure at the edge): a person reaches in from outside, while objects on the
   table lie inside the view (an object the view cuts is taken for the person: the safe side);
   Beside it, :func:`colour_reaching_in`: a region of the person's colour (skin-like or saturated white)
   that reaches the edge of the view, however flat: a hand laid flat on the table stands 5-20 mm above it,
   too little for the depth to tell from a box lid (in one development frame the whole hand did so);
3. :func:`grow_person`: the parts that continue it where the depth misses them (an over-exposed forearm's top,
   holes) or colour marks them (skin-like or saturated white, :func:`person_colour`: not where that colour
   covers a quarter of the view, a pale table that would otherwise be taken whole, as in the simulator's
   pink-white scenes), within ``grow_m`` (8 cm, a forearm's width) of it; then its holes filled.

A held object is part of what reaches in (it stands above the table, connected to the hand), so it is avoided
with the hand. Without depth (no valid pixel, or no intrinsics) the segmenter falls back to
:func:`colour_person`, the RGB-only mode: skin-coloured regions, kept where they reach the edge of the view.
"""

from __future__ import annotations

import numpy as np

from ..sim.camera import Intrinsics
from ..sim.segment import HandSegmenter, SkinSegmenter
from .config import PolicyError
from .tabletop import TabletopError, fit_table_plane, height_above_plane

__all__ = ["PersonSegmenter", "FRAME_SEGMENTERS", "make_frame_segmenter", "table_heights", "reaching_in",
           "colour_reaching_in", "grow_person", "colour_person", "colour_hint", "person_colour", "TRIAL_SEGMENTERS"]


def _disc(radius_px: int):
    import cv2

    r = max(1, int(radius_px))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _edge_zone(shape: tuple[int, int], width_px: int) -> np.ndarray:
    zone = np.zeros(shape, dtype=bool)
    w = max(1, int(width_px))
    zone[:w], zone[-w:], zone[:, :w], zone[:, -w:] = True, True, True, True
    return zone


def table_heights(depth: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Step 1: H×W height (m) of every pixel above the fitted table plane (nan without depth)."""
    try:
        plane = fit_table_plane(depth, intr)
    except TabletopError as exc:
        raise PolicyError(f"person segmenter: {exc}") from None
    return height_above_plane(depth, intr, plane)


def _connected_to(seeds: np.ndarray, region: np.ndarray) -> np.ndarray:
    """The pixels of ``region`` (8-connected) in a component that holds a pixel of ``seeds``."""
    import cv2

    n, labels = cv2.connectedComponents(region.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, dtype=bool)
    keep[np.unique(labels[seeds & region])] = True
    keep[0] = False
    return keep[labels]


def reaching_in(height: np.ndarray, *, min_height_m: float = 0.015, min_rise_m: float = 0.03,
                edge_px: int = 3) -> np.ndarray:
    """Step 2: H×W bool, the surfaces at least ``min_height_m`` above the table that reach the edge of the view
    (within ``edge_px``, or through unmeasured depth connected to it) and rise ``min_rise_m`` somewhere (an arm
    is thicker than a sheet of paper at the edge)."""
    import cv2

    unknown = ~np.isfinite(height)
    above = np.nan_to_num(height, nan=-np.inf) >= min_height_m
    edge = _edge_zone(height.shape, edge_px)
    # depth missing along the edge of the view (saturation, the stereo shadow) continues what it touches
    edge = edge | _connected_to(edge, unknown)
    edge = cv2.dilate(edge.astype(np.uint8), _disc(1)).astype(bool)
    n, labels = cv2.connectedComponents(above.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(height.shape, dtype=bool)
    lab = labels.ravel()
    reaches = np.bincount(lab, weights=edge.ravel(), minlength=n) > 0
    top = np.full(n, -np.inf)
    np.maximum.at(top, lab, np.nan_to_num(height, nan=-np.inf).ravel())
    keep = reaches & (top >= min_rise_m)
    keep[0] = False
    return keep[labels]


def colour_hint(rgb: np.ndarray) -> np.ndarray:
    """H×W bool: skin-like colour (:class:`~qfaap.sim.segment.SkinSegmenter`'s ranges, before its blob filter)
    or saturated white, as an over-exposed forearm is."""
    import cv2

    rgb = np.ascontiguousarray(np.asarray(rgb, dtype=np.uint8)[..., :3])
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    white = (hsv[..., 2] >= 215) & (hsv[..., 1] <= 60)
    return SkinSegmenter().colour_mask(rgb) | white


def colour_reaching_in(rgb: np.ndarray, *, edge_px: int = 3, min_area: float = 0.002,
                       max_area: float = 0.25) -> np.ndarray:
    """Step 2, by colour: H×W bool, the regions of :func:`colour_hint` (opened against speckle) that reach the
    edge of the view and cover between ``min_area`` and ``max_area`` of it. The upper bound keeps a
    skin-coloured table or a white wall, which reach the edge too, from being taken for the person by colour
    alone (depth still finds a person standing on them)."""
    import cv2

    hint = cv2.morphologyEx(colour_hint(rgb).astype(np.uint8), cv2.MORPH_OPEN, _disc(2))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(hint, connectivity=8)
    if n <= 1:
        return np.zeros(hint.shape, dtype=bool)
    area = stats[:, cv2.CC_STAT_AREA] / hint.size
    edge = np.bincount(labels.ravel(), weights=_edge_zone(hint.shape, edge_px).ravel(), minlength=n) > 0
    keep = edge & (area >= min_area) & (area <= max_area)
    keep[0] = False
    return keep[labels]


def person_colour(rgb: np.ndarray, *, max_area: float = 0.25) -> np.ndarray:
    """H×W bool: :func:`colour_hint` less its regions larger than ``max_area`` of the view: a table or a wall of
    the person's colour is the background, and colour says nothing there."""
    import cv2

    hint = colour_hint(rgb)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(hint.astype(np.uint8), connectivity=8)
    small = stats[:, cv2.CC_STAT_AREA] <= max_area * hint.size
    small[0] = False
    return small[labels]


def grow_person(person: np.ndarray, height: np.ndarray, rgb: np.ndarray, *, grow_px: int) -> np.ndarray:
    """Step 3: ``person`` with what continues it into pixels that have no depth or have the person's colour
    (:func:`person_colour`), whatever their depth (a stereo camera loses an over-exposed forearm's top and
    smears the table's depth over a limb's rim): such pixels connected to it and within ``grow_px`` of it; then
    closed and its holes filled."""
    import cv2

    if not person.any():
        return person
    near = cv2.dilate(person.astype(np.uint8), _disc(grow_px)).astype(bool)
    candidate = near & (~np.isfinite(height) | person_colour(rgb))
    seed = cv2.dilate(person.astype(np.uint8), _disc(1)).astype(bool)
    grown = person | _connected_to(seed, candidate)
    grown = cv2.morphologyEx(grown.astype(np.uint8), cv2.MORPH_CLOSE, _disc(2)).astype(bool)
    return _fill_holes(grown)


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """``mask`` with every background region that does not reach the edge of the view filled."""
    background = ~mask
    outside = _connected_to(_edge_zone(mask.shape, 1), background)
    return mask | (background & ~outside)


def colour_person(rgb: np.ndarray, *, min_area: float = 0.002) -> np.ndarray:
    """The RGB-only mode: skin-coloured regions (opened and closed) that reach the edge of the view, or, when
    none does, the largest such region of at least ``min_area`` of the frame. (Without depth, saturated white
    is no hint: it marks paper, cards and a chessboard as readily as an over-exposed arm.)"""
    import cv2

    m = SkinSegmenter().colour_mask(rgb).astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disc(2))
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disc(3)).astype(bool)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(m.shape, dtype=bool)
    big = stats[:, cv2.CC_STAT_AREA] >= min_area * m.size
    edge = np.bincount(labels.ravel(), weights=_edge_zone(m.shape, 2).ravel(), minlength=n) > 0
    keep = big & edge
    keep[0] = False
    if not keep.any():
        areas = np.where(big, stats[:, cv2.CC_STAT_AREA], 0)
        areas[0] = 0
        if areas.max() > 0:
            keep[int(np.argmax(areas))] = True
    return _fill_holes(keep[labels])


class PersonSegmenter(HandSegmenter):
    """The person reaching into a tabletop view (see the module docstring): from depth and the table plane
    with colour as a hint, or from colour alone (:func:`colour_person`) when the frame has no depth."""

    name = "person"

    def __init__(self, *, min_height_m: float = 0.015, min_rise_m: float = 0.03, grow_m: float = 0.08,
                 edge_px: int = 3):
        self.min_height_m, self.min_rise_m, self.grow_m, self.edge_px = min_height_m, min_rise_m, grow_m, edge_px

    def segment(self, rgb, depth=None, seg=None, intrinsics: Intrinsics | None = None) -> np.ndarray:
        rgb = np.asarray(rgb)
        if depth is None or intrinsics is None:
            return colour_person(rgb)
        depth = np.asarray(depth, dtype=np.float32)
        if depth.shape != rgb.shape[:2]:
            raise PolicyError(f"person segmenter: depth {depth.shape[1]}x{depth.shape[0]} is not the colour frame's "
                              f"{rgb.shape[1]}x{rgb.shape[0]}")
        valid = np.isfinite(depth) & (depth > 0)
        if not valid.any():   # a blank depth frame (a camera warming up) says no more than none
            return colour_person(rgb)
        height = table_heights(depth, intrinsics)
        person = reaching_in(height, min_height_m=self.min_height_m, min_rise_m=self.min_rise_m,
                             edge_px=self.edge_px) | colour_reaching_in(rgb, edge_px=self.edge_px)
        z = float(np.median(depth[valid]))
        return grow_person(person, height, rgb, grow_px=int(round(self.grow_m * intrinsics.fx / z)))


#: the segmenters a recorded frame may name (``person``: this module's; the others: :mod:`qfaap.sim.segment`)
FRAME_SEGMENTERS = ("person", "skin", "onnx")
#: the segmenters a simulated trial may name: the renderer's truth (``sim``) or any a recorded frame may
TRIAL_SEGMENTERS = ("sim",) + FRAME_SEGMENTERS


def make_frame_segmenter(kind: str = "person", onnx_model=None, kinds=FRAME_SEGMENTERS) -> HandSegmenter:
    """The segmenter a command names for recorded frames (or, with ``kinds=TRIAL_SEGMENTERS``, for simulated
    trials: ``sim`` gives None, the caller's ground truth), checked first (a bad name or a missing ONNX model
    is a one-line error)."""
    from ..sim.segment import check_segmenter, make_segmenter

    kind = check_segmenter(kind, onnx_model, kinds)
    return PersonSegmenter() if kind == "person" else make_segmenter(kind, onnx_model, kinds=kinds)
