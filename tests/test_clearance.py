"""The gripper clearance: finger-pad geometry, and the policy's top-K choice of a grasp that clears the hand."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
import torch

from qfaap.models import create_model
from qfaap.models.base import GraspMaps
from qfaap.policy.clearance import FINGER_DEPTH, FINGER_WIDTH, pad_corners_px, pad_extent, pad_hand_distance
from qfaap.policy.config import PolicyConfig, PolicyError
from qfaap.policy.grasp_policy import QfaapPolicy
from qfaap.sim.camera import Intrinsics

SIZE = 96
INTR = Intrinsics.centred(SIZE)   # fx = fy = 612
OPENING = 20.0                    # px, the width map of the fixed maps below


def test_finger_dimensions_match_the_mounted_mesh():
    pybullet_data = pytest.importorskip("pybullet_data")
    path = Path(pybullet_data.getDataPath()) / "xarm" / "xarm_gripper" / "meshes" / "left_finger.STL"
    if not path.is_file():
        pytest.skip(f"{path} not installed")
    raw = path.read_bytes()
    n = struct.unpack("<I", raw[80:84])[0]
    tri = np.frombuffer(raw[84:84 + 50 * n], dtype=np.dtype([("n", "<3f4"), ("v", "<9f4"), ("a", "<u2")]))
    v = tri["v"].reshape(-1, 3).astype(np.float64)
    tip = v[v[:, 2] > v[:, 2].max() - 0.02]           # the fingertip: the last 20 mm of the finger
    extent = tip.max(axis=0) - tip.min(axis=0)
    assert extent[0] == pytest.approx(FINGER_WIDTH, abs=5e-4)   # across the closing direction
    assert extent[1] == pytest.approx(FINGER_DEPTH, abs=5e-4)   # along it


def test_pad_corners_by_hand():
    z = 0.6
    inner, outer = pad_extent(0.02, 0.03)
    assert (inner, outer) == pytest.approx((0.01, 0.015 + FINGER_DEPTH))
    # angle 0: closing along +x on screen; pixels per metre = 612 / 0.6 = 1020
    c = pad_corners_px([[40.0, 30.0, 0.0]], inner, outer, z, INTR)[0]
    k = 612 / z
    xs_right = sorted({round(v, 6) for v in c[0, :, 0]})
    assert xs_right == pytest.approx([40 + k * inner, 40 + k * outer])
    assert sorted({round(v, 6) for v in c[1, :, 0]}) == pytest.approx([40 - k * outer, 40 - k * inner])
    assert sorted({round(v, 6) for v in c[0, :, 1]}) == pytest.approx([30 - k * FINGER_WIDTH / 2,
                                                                      30 + k * FINGER_WIDTH / 2])
    # angle pi/2: closing along screen up/down; a half-height focal length halves the pads' rows
    squat = Intrinsics(SIZE, SIZE, 612.0, 306.0, 47.5, 47.5)
    c = pad_corners_px([[40.0, 30.0, math.pi / 2]], inner, outer, z, squat)[0]
    assert c[:, :, 0].min() == pytest.approx(40 - k * FINGER_WIDTH / 2)
    assert c[:, :, 1].max() == pytest.approx(30 + 0.5 * k * outer)


def test_pad_hand_distance_by_hand():
    z = 0.612                     # 1 px = 1 mm
    g = np.array([[50.0, 50.0, 0.0]])
    hand = np.zeros((SIZE, SIZE), bool)
    assert pad_hand_distance(g, 0.01, 0.03, z, INTR, hand)[0] == math.inf
    hand[50, 85] = True           # 35 mm along the closing axis: 5 mm beyond the pad's back
    assert pad_hand_distance(g, 0.01, 0.03, z, INTR, hand)[0] == pytest.approx(0.005)
    hand[:] = False
    hand[50, 55] = True           # between the pads, 5 mm from the inner face
    assert pad_hand_distance(g, 0.01, 0.03, z, INTR, hand)[0] == pytest.approx(0.005)
    hand[:] = False
    hand[50 + 19, 50 - 33] = True  # beyond the far pad's corner: 3 mm out along, 3 mm out across
    assert pad_hand_distance(g, 0.01, 0.03, z, INTR, hand)[0] == pytest.approx(math.hypot(0.003, 0.003))
    hand[50, 30] = True            # on the far pad
    assert pad_hand_distance(g, 0.01, 0.03, z, INTR, hand)[0] == 0.0


# ----------------------------------------------------------------------------- the policy on fixed maps


def _blob(x: float, y: float, peak: float, sigma: float = 3.0) -> torch.Tensor:
    yy, xx = torch.meshgrid(torch.arange(SIZE, dtype=torch.float32), torch.arange(SIZE, dtype=torch.float32),
                            indexing="ij")
    return peak * torch.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma ** 2))


@pytest.fixture
def fixed_policy():
    """A policy whose network always answers the same maps: angle 0, opening 20 px, given quality peaks."""
    torch.manual_seed(0)
    model = create_model("ggcnn", in_channels=3, channel_size=4, input_size=SIZE).eval()
    peaks: list[tuple[float, float, float]] = []

    def hook(module, inputs, out):
        q = sum((_blob(*p) for p in peaks), torch.zeros(SIZE, SIZE)).view(1, 1, SIZE, SIZE)
        ones = torch.ones_like(q)
        return GraspMaps(q, ones, torch.zeros_like(q), ones * OPENING / (SIZE / 2))

    model.register_forward_hook(hook)

    def make(peak_list, **cfg):
        peaks[:] = peak_list
        # these tests are about the finger-pad test; the 3D box check has its own (tests/test_select.py)
        return QfaapPolicy(model, None, PolicyConfig(min_quality=0.2, **{"clearance_check": "pads", **cfg}))

    return make


def _block(rows: slice, cols: slice) -> np.ndarray:
    m = np.zeros((SIZE, SIZE), bool)
    m[rows, cols] = True
    return m


def _rgb() -> np.ndarray:
    return np.full((SIZE, SIZE, 3), 120, np.uint8)


def test_clearance_rejects_a_grasp_whose_pad_crosses_the_hand(fixed_policy):
    depth = np.full((SIZE, SIZE), 0.6, np.float32)
    # A (best) at x=30, B at x=70. At 0.6 m A's left pad spans x 0.6-20 px and rows 32-64: the hand
    # block lies on it, off A's centre and more than 30 mm from B's pads.
    peaks = [(30.0, 48.0, 1.0), (70.0, 48.0, 0.8)]
    hand = _block(slice(44, 53), slice(2, 9))
    off = fixed_policy(peaks).run(_rgb(), depth, hand, intrinsics=INTR, methods=["original", "original-sz"])
    assert off["original"].grasp[0] == 30 and off["original"].clearance_depth is None
    on = fixed_policy(peaks, clearance_mm=10).run(_rgb(), depth, hand, intrinsics=INTR,
                                                  methods=["original", "original-sz"])
    for m in ("original", "original-sz"):
        o = on[m]
        assert (o.grasp[0], o.grasp[1]) == (70, 48), m
        assert o.candidates_rejected == 1 and o.clearance_depth == "grasp" and o.no_grasp_reason is None
        assert o.pad_hand_distance_mm > 30
        assert o.robot is not None
    # the same hand moved 20 mm below A's pads: A clears it and is kept
    clear = fixed_policy(peaks, clearance_mm=10).run(_rgb(), depth, _block(slice(85, 90), slice(2, 9)),
                                                     intrinsics=INTR, methods=["original"])["original"]
    assert clear.grasp[0] == 30 and clear.candidates_rejected == 0
    assert clear.pad_hand_distance_mm == pytest.approx((85 - (48 + 0.016 * 612 / 0.6)) * 0.6 / 612 * 1000)
    # no hand: the clearance changes nothing
    bare = fixed_policy(peaks, clearance_mm=10).run(_rgb(), depth, None, intrinsics=INTR, methods=["original"])
    np.testing.assert_array_equal(bare["original"].grasp, off["original"].grasp)


def _outer_px(z: float) -> float:
    """Centre to the back of a pad in px at depth z (opening 20 px, Eq. 17 with the default scale/offset)."""
    stroke = OPENING * z / 612 + 0.01
    return (stroke / 2 + FINGER_DEPTH) * 612 / z


def test_clearance_scales_with_depth(fixed_policy):
    # One candidate at x=48; a hand column at x=75. The pads' back lies 33.3 px out at 0.5 m (over the
    # hand) but 21.6 px out at 1.0 m (5.4 px = 8.8 mm short of it).
    peaks = [(48.0, 48.0, 1.0)]
    hand = _block(slice(44, 53), slice(75, 78))
    near = fixed_policy(peaks, clearance_mm=5).run(_rgb(), np.full((SIZE, SIZE), 0.5, np.float32), hand,
                                                   intrinsics=INTR, methods=["original"])["original"]
    assert near.grasp is None and near.candidates_rejected == 1
    assert near.no_grasp_reason == "all 1 candidates' finger pads come within 5 mm of the hand"
    far = fixed_policy(peaks, clearance_mm=5).run(_rgb(), np.full((SIZE, SIZE), 1.0, np.float32), hand,
                                                  intrinsics=INTR, methods=["original"])["original"]
    expected = (75 - 48 - _outer_px(1.0)) * 1.0 / 612 * 1000
    assert far.grasp is not None and far.pad_hand_distance_mm == pytest.approx(expected, abs=1e-3)
    assert 8 < expected < 10
    stricter = fixed_policy(peaks, clearance_mm=10).run(_rgb(), np.full((SIZE, SIZE), 1.0, np.float32), hand,
                                                        intrinsics=INTR, methods=["original"])["original"]
    assert stricter.grasp is None


def test_clearance_depth_without_depth_at_the_grasp(fixed_policy):
    peaks = [(48.0, 48.0, 1.0)]
    hand = _block(slice(44, 53), slice(75, 78))
    holes = np.full((SIZE, SIZE), 1.0, np.float32)
    holes[40:57, 40:57] = 0.0                     # no valid depth at the grasp: the frame's median is used
    out = fixed_policy(peaks, clearance_mm=5).run(_rgb(), holes, hand, intrinsics=INTR,
                                                  methods=["original"])["original"]
    assert out.clearance_depth == "frame-median"
    assert out.pad_hand_distance_mm == pytest.approx((75 - 48 - _outer_px(1.0)) / 612 * 1000, abs=1e-3)
    # a frame without any depth image scales the pads with clearance_depth_m, and says so
    assumed = fixed_policy(peaks, clearance_mm=5, clearance_depth_m=0.5).run(
        _rgb(), None, hand, intrinsics=INTR, methods=["original"])["original"]
    assert assumed.grasp is None and assumed.clearance_depth == "assumed" and assumed.robot is None
    with pytest.raises(PolicyError, match="needs a depth image or clearance_depth_m"):
        fixed_policy(peaks, clearance_mm=5).run(_rgb(), None, hand, intrinsics=INTR, methods=["original"])
    with pytest.raises(PolicyError, match="needs the camera intrinsics"):
        fixed_policy(peaks, clearance_mm=5).run(_rgb(), holes, hand, methods=["original"])


def test_candidates_limit_the_search(fixed_policy):
    # three peaks, the best two on the hand's side: K = 2 finds no grasp, K = 3 takes the third
    peaks = [(30.0, 48.0, 1.0), (30.0, 20.0, 0.9), (75.0, 48.0, 0.7)]
    hand = _block(slice(10, 60), slice(2, 6))
    depth = np.full((SIZE, SIZE), 0.6, np.float32)
    two = fixed_policy(peaks, clearance_mm=5, candidates=2).run(_rgb(), depth, hand, intrinsics=INTR,
                                                                methods=["original"])["original"]
    assert two.grasp is None and two.candidates_rejected == 2
    three = fixed_policy(peaks, clearance_mm=5, candidates=3).run(_rgb(), depth, hand, intrinsics=INTR,
                                                                  methods=["original"])["original"]
    assert three.grasp[0] == 75 and three.candidates_rejected == 2


@pytest.mark.parametrize("kw, match", [
    ({"clearance_mm": -1.0}, "clearance_mm must be >= 0"),
    ({"candidates": 0}, "candidates must be an integer >= 1"),
    ({"candidate_spacing_px": 0}, "candidate_spacing_px must be >= 1"),
    ({"clearance_depth_m": 0.0}, "clearance_depth_m must be > 0"),
    ({"adjacent_jump_mm": -2.0}, "adjacent_jump_mm must be >= 0"),
])
def test_bad_settings_are_one_line_errors(kw, match):
    with pytest.raises(PolicyError, match=match) as err:
        PolicyConfig(**kw)
    assert "\n" not in str(err.value)
