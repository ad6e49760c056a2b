"""Grasp selection with the 3D gripper check: the recommended methods' whole-map search on free objects, and
``clearance_mm`` judged by the box check on any method (fixed network maps on a synthetic depth frame)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from qfaap.models import create_model
from qfaap.models.base import GraspMaps
from qfaap.policy.config import PolicyConfig
from qfaap.policy.grasp_policy import QfaapPolicy
from qfaap.sim.camera import Intrinsics

SIZE = 156                           # a multiple of 12 (GG-CNN)
INTR = Intrinsics.centred(SIZE)      # fx 612: about 1 mm a pixel at 0.6 m
TABLE = 0.60                         # m, z-depth of the table
OPENING = 20.0                       # px, the width map of the fixed maps


def _blob(x, y, peak, sigma=4.0):
    yy, xx = torch.meshgrid(torch.arange(SIZE, dtype=torch.float32), torch.arange(SIZE, dtype=torch.float32),
                            indexing="ij")
    return peak * torch.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma ** 2))


@pytest.fixture
def fixed_policy():
    """A policy whose network answers fixed maps: angle 0 (closing along x), opening 20 px, given quality peaks."""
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
        return QfaapPolicy(model, None, PolicyConfig(min_quality=0.2, **cfg))

    return make


def _scene(free_object: bool = True):
    """Depth and hand mask: object A (cols 30-60, 40 mm tall) touched by the hand (cols 61-80, 36 mm), and
    object B (cols 122-147, 30 mm) far from both, on a flat table."""
    depth = np.full((SIZE, SIZE), TABLE, np.float32)
    depth[60:100, 30:61] = TABLE - 0.040
    hand = np.zeros((SIZE, SIZE), bool)
    hand[60:100, 61:81] = True
    depth[hand] = TABLE - 0.036
    if free_object:
        depth[60:100, 122:148] = TABLE - 0.030
    return depth, hand


def _rgb():
    return np.full((SIZE, SIZE, 3), 128, np.uint8)


A, B, TABLE_PEAK = (45.0, 80.0, 0.95), (135.0, 80.0, 0.6), (100.0, 130.0, 0.8)


def test_the_recommended_method_grasps_the_free_object_though_the_touched_one_rates_higher(fixed_policy):
    depth, hand = _scene()
    outs = fixed_policy([A, B, TABLE_PEAK]).run(_rgb(), depth, hand, intrinsics=INTR,
                                                 methods=["original", "original-sz", "recommended"])
    assert outs["original"].grasp[0] == pytest.approx(45.0, abs=1)      # the touched object, beside the hand
    rec = outs["recommended"]
    assert rec.grasp is not None and 122 <= rec.grasp[0] <= 147   # on the free object (cols 122-147)
    assert rec.candidates_checked >= 1 and rec.robot is not None


def test_without_a_free_object_it_refuses_rather_than_grasp_the_table(fixed_policy):
    depth, hand = _scene(free_object=False)
    rec = fixed_policy([A, TABLE_PEAK]).run(_rgb(), depth, hand, intrinsics=INTR,
                                            methods=["recommended"])["recommended"]
    assert rec.grasp is None and "no free object" in rec.no_grasp_reason
    # adjacent-sz, without the object-aware search, grasps the bare table
    adj = fixed_policy([A, TABLE_PEAK]).run(_rgb(), depth, hand, intrinsics=INTR,
                                            methods=["adjacent-sz"])["adjacent-sz"]
    assert adj.grasp is not None and depth[int(adj.grasp[1]), int(adj.grasp[0])] == TABLE


def test_a_free_object_too_close_to_the_hand_for_the_gripper_is_refused(fixed_policy):
    # an object 20 px past the hand's edge: free (it does not touch the hand), but a finger would
    depth, hand = _scene(free_object=False)
    depth[60:100, 100:113] = TABLE - 0.030
    rec = fixed_policy([(106.0, 80.0, 0.7)]).run(_rgb(), depth, hand, intrinsics=INTR,
                                                 methods=["recommended"])["recommended"]
    assert rec.grasp is None and rec.rejected_hand > 0


def test_clearance_on_any_method_is_judged_by_the_3d_gripper(fixed_policy):
    # a tall hand (60 mm); the best peak lies on the table 45 px past its edge, a second one far from it
    depth = np.full((SIZE, SIZE), TABLE, np.float32)
    hand = np.zeros((SIZE, SIZE), bool)
    hand[85:105, 61:81] = True
    depth[hand] = TABLE - 0.060
    depth[5:26, 138:153] = TABLE - 0.020     # a small object far from the hand
    peaks = [(125.0, 95.0, 0.9), (145.0, 15.0, 0.5)]
    run = lambda **cfg: fixed_policy(peaks, **cfg).run(_rgb(), depth, hand, intrinsics=INTR,  # noqa: E731
                                                       methods=["original"])["original"]
    assert run().grasp[0] == pytest.approx(125.0, abs=1)
    # the finger pads clear the hand by more than 10 mm, so the older pad test lets it through...
    assert run(clearance_mm=10, clearance_check="pads").grasp[0] == pytest.approx(125.0, abs=1)
    # ... but the gripper's knuckles, above the pads, would come down on the hand
    boxed = run(clearance_mm=10)
    assert boxed.grasp is not None and boxed.rejected_hand >= 1
    assert (boxed.grasp[0], boxed.grasp[1]) == pytest.approx((145.0, 15.0), abs=1)


def test_the_recommended_methods_need_depth_and_intrinsics(fixed_policy):
    from qfaap.policy.config import PolicyError

    depth, hand = _scene()
    with pytest.raises(PolicyError, match="recommended.*depth"):
        fixed_policy([B]).run(_rgb(), None, hand, intrinsics=INTR, methods=["recommended"])
    with pytest.raises(PolicyError, match="recommended.*intrinsics"):
        fixed_policy([B]).run(_rgb(), depth, hand, methods=["recommended"])
